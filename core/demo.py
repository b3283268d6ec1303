"""``fz demo``: the main job on the embedded default data, end to end.

1. the body models (sizes, BODY_25 sanity, a picture);
2. a small synthetic PROX-layout recording set (``fz synth --preset demo``), with ground truth;
3. fits by the three compared methods (SMPLify-D, PROX-D, FZ-TSV) through the fitting API
   (``core/fit/api.py``, as ``fz fit`` does), resumable;
4. the paper's tables and the by-visibility plot (``fz eval``).

Everything goes under ``--out`` (default ``out/demo``); a second run reuses what is done.
"""
from __future__ import annotations

from pathlib import Path

from .fit.config import COMPARED


def register(p):
    p.add_argument("--out", default="out/demo", help="output folder")
    p.add_argument("--methods", default=",".join(COMPARED), help="comma-separated methods to fit")
    p.add_argument("--seed", type=int, default=7, help="seed of the synthetic demo data (not the tuning seed)")


def _command_args(register, argv: list[str]):
    """The arguments another ``fz`` command would parse from ``argv``, with its own defaults (so
    a new option of that command needs no change here)."""
    import argparse

    parser = argparse.ArgumentParser()
    register(parser)
    return parser.parse_args(argv)


def run(args):
    import dataclasses
    import time

    from tqdm import tqdm

    from .body import load_body_model
    from .body.show import register_models, run_models
    from .data import ProxDataset
    from .evaluation.cli import register as register_eval
    from .evaluation.cli import run as run_eval
    from .fit.api import FitRequest, fit_run, open_run
    from .fit.config import canonical_method
    from .synth.generate import PRESETS, generate

    out = Path(args.out)
    t0 = time.time()
    print("== 1/4 body models ==", flush=True)
    run_models(_command_args(register_models, ["--out", str(out / "models")]))

    data = out / "data"
    print(f"== 2/4 synthetic data -> {data} ==", flush=True)
    if not (data / "synth.json").is_file():
        generate(data, dataclasses.replace(PRESETS["demo"], seed=args.seed), overwrite=True)
    ds = ProxDataset(data)

    methods = [canonical_method(m.strip()) for m in args.methods.split(",") if m.strip()]
    print(f"== 3/4 fitting {len(ds.recordings())} recordings with {', '.join(methods)} ==", flush=True)
    runs = [open_run(FitRequest(data=str(data), recording=rec, method=m, out=str(out / "results" / m), resume=True),
                     dataset=ds) for m in methods for rec in ds.recordings()]
    model = load_body_model("anny")
    with tqdm(total=sum(len(r.names) for r in runs), desc="fz demo: fits", unit="frame") as bar:
        for run_ in runs:
            for event in fit_run(run_, model):
                if event.outcome is not None:
                    bar.set_postfix_str(f"{run_.method} {run_.request.recording}/{event.outcome.name} "
                                        f"{event.outcome.status}")
                    bar.update(1)

    print("== 4/4 tables ==", flush=True)
    run_eval(_command_args(register_eval, ["--data", str(data), "--results", str(out / "results"),
                                           "--out", str(out / "report"), "--no-progress"]))
    print(f"fz demo: done in {time.time() - t0:.0f} s; report in {out / 'report' / 'report.md'}, "
          f"previews in {data / 'previews'}")
    return 0
