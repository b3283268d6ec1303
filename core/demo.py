"""``fz demo``: the main job on the embedded default data, end to end.

1. the body models (sizes, BODY_25 sanity, a picture);
2. a small synthetic PROX-layout recording set (``fz synth --preset demo``), with ground truth;
3. fits by the three methods (``fz fit``: SMPLify-D, PROX-D, ours), resumable;
4. the paper's tables and the by-visibility plot (``fz eval``).

Everything goes under ``--out`` (default ``out/demo``); a second run reuses what is done.
"""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

METHODS = ("smplify-d", "prox-d", "ours")


def register(p):
    p.add_argument("--out", default="out/demo", help="output folder")
    p.add_argument("--methods", default=",".join(METHODS), help="comma-separated methods to fit")
    p.add_argument("--seed", type=int, default=7, help="seed of the synthetic demo data (not the tuning seed)")


def run(args):
    import dataclasses
    import time

    from .body.show import run_models
    from .data import ProxDataset
    from .evaluation.cli import run as run_eval
    from .fit.cli import run as run_fit
    from .synth.generate import PRESETS, generate

    out = Path(args.out)
    t0 = time.time()
    print("== 1/4 body models ==", flush=True)
    run_models(SimpleNamespace(out=str(out / "models"), smplx=None))

    data = out / "data"
    print(f"== 2/4 synthetic data -> {data} ==", flush=True)
    if not (data / "synth.json").is_file():
        generate(data, dataclasses.replace(PRESETS["demo"], seed=args.seed), overwrite=True)
    ds = ProxDataset(data)

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    print(f"== 3/4 fitting {len(ds.recordings())} recordings with {', '.join(methods)} ==", flush=True)
    for method in methods:
        for rec in ds.recordings():
            run_fit(SimpleNamespace(data=str(data), recording=rec, frames=None, method=method,
                                    out=str(out / "results" / method), resume=True, overwrite=False, set=[],
                                    body_model="anny", model_path=None, no_warm_start=False, no_progress=False))

    print("== 4/4 tables ==", flush=True)
    run_eval(SimpleNamespace(data=str(data), results=str(out / "results"), out=str(out / "report"), no_progress=True))
    print(f"fz demo: done in {time.time() - t0:.0f} s; report in {out / 'report' / 'report.md'}, "
          f"previews in {data / 'previews'}")
    return 0
