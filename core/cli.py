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
}


def _optional_commands():
    """Commands whose modules exist in this checkout (later issues add more)."""
    extra = {
        "synth": (".synth.cli", "write a synthetic PROX-layout dataset with ground truth"),
        "fit": (".fit.cli", "fit bodies to PROX-layout recordings (smplify-d, prox-d, ours)"),
        "eval": (".evaluation.cli", "tables and plots of the paper's metrics over fitted results"),
        "train": (".freezone.train", "train the free-zone network (FZNet)"),
        "bench": (".bench", "time every fitting stage and term"),
        "demo": (".demo", "the whole pipeline on a small embedded synthetic recording"),
    }
    from importlib.util import find_spec

    found = {}
    for name, (mod, helptext) in extra.items():
        try:
            if find_spec(mod, __package__) is not None:
                found[name] = (mod, helptext)
        except ModuleNotFoundError:
            pass
    return found


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fz", description="FZ Fit: 3D bodies from RGB-D frames in scanned rooms, occlusions included.")
    parser.add_argument("-v", "--verbose", action="store_true", help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    commands = {**COMMANDS, **_optional_commands()}
    for name, (mod, helptext) in commands.items():
        p = sub.add_parser(name, help=helptext, description=helptext)
        module = importlib.import_module(mod, __package__)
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
