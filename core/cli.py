"""The ``fz`` command line: one entry, one sub-command per job.

Each sub-command lives in its own module, which defines ``register_<name>(parser)`` and
``run_<name>(args)`` (or plain ``register``/``run``) and keeps heavy imports inside its functions
so that ``fz --help`` stays quick. Exit status: 0 on success, 1 on a user error
(the message names the file or parameter), 2 on bad usage, 130 on Ctrl-C.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

from .errors import FZError

# name -> (module, one-line help). Modules are imported only when their command runs.
COMMANDS = {
    "models": (".body.show", "show the body models: sizes, BODY_25 on the rest pose, a picture"),
    "warm": (".body.show", "build the body models' caches (Anny's takes about a minute the first time)"),
    "synth": (".synth.cli", "write a synthetic PROX-layout dataset with ground truth"),
    "capture": (".capture.cli", "your own RGB-D capture: `fz capture import SRC --out DATA` (keypoints, mask, room found for you)"),
    "fit": (".fit.cli", "fit bodies to PROX-layout recordings (smplify-d, prox-d, fz-tsv)"),
    "fit-many": (".fit.many_cli", "fit whole datasets on many processes or machines (Dask)"),
    "eval": (".evaluation.cli", "tables and plots of the paper's metrics over fitted results"),
    "train": (".freezone.train", "train the free-zone network (FZNet)"),
    "demo": (".demo", "the whole pipeline on a small embedded synthetic recording"),
}

# Commands that live outside the shipped engine (``fz bench``: benchmarks/fit_bench.py) are
# found through this entry-point group of the installed distribution (pyproject.toml), so the
# engine never imports them: name -> module path.
PLUGIN_GROUP = "fz.commands"


def _plugin_commands() -> dict:
    """Commands registered under ``PLUGIN_GROUP`` whose module can be found (a source checkout
    has ``benchmarks/``; an installed extension does not)."""
    from importlib.metadata import entry_points
    from importlib.util import find_spec

    found = {}
    for ep in entry_points(group=PLUGIN_GROUP):
        try:
            if find_spec(ep.value) is not None:
                found[ep.name] = (ep.value, None)
        except (ModuleNotFoundError, ValueError):
            pass
    return found


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fz", description="FZ Fit: 3D bodies from RGB-D frames in scanned rooms, occlusions included.")
    parser.add_argument("-v", "--verbose", action="store_true", help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    commands = {**COMMANDS, **_plugin_commands()}
    for name, (mod, helptext) in commands.items():
        module = importlib.import_module(mod, __package__)
        if helptext is None:  # a plugin says its one-line help in ``HELP``
            helptext = getattr(module, "HELP", name)
        p = sub.add_parser(name, help=helptext, description=helptext)
        register = getattr(module, f"register_{name}", None) or module.register
        register(p)
        p.set_defaults(_module=mod, _name=name)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if not args.command:
        parser.print_help()
        return 2
    module = importlib.import_module(args._module, __package__)
    run = getattr(module, f"run_{args._name}", None) or module.run
    try:
        return int(run(args) or 0)
    except FZError as exc:
        print(f"fz {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"fz {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
