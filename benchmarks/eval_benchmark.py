"""Fit every recording of a PROX-layout set with several methods, then print ``fz eval``'s tables.

    .venv/bin/python benchmarks/eval_benchmark.py --data DATA --results OUT
        [--methods smplify-d,prox-d,ours] [--recordings A,B | --every N] [--jobs 2] [--set KEY=VALUE ...]

One (method, recording) per task, spread over ``--jobs`` worker processes (each loads the body
model once and fits with one torch thread, so two jobs use both cores of a 2-core machine).
Results go to ``OUT/<method>/`` in the layout of ``fz fit`` and are resumable: a rerun skips
finished frames, so an interrupted evaluation goes on where it stopped. Then ``fz eval --data
DATA --results OUT`` writes ``OUT/eval/report.md`` (+ CSVs, plot) and the overall table is printed.
``--every N`` keeps every N-th recording (a quicker, still mixed subset).
"""
import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

_MODEL = None


def _init_worker():
    global _MODEL
    import torch

    from core.body import load_body_model

    torch.set_num_threads(1)
    _MODEL = load_body_model("anny")


def _fit_task(data, results, method, recording, sets):
    """Fit one recording with one method (resuming); returns (method, recording, counts, seconds)."""
    from core.data import ProxDataset
    from core.fit.batch import fit_recording
    from core.fit.config import load_config

    t0 = time.time()
    ds = ProxDataset(data)
    cfg = load_config(method, sets)
    method = cfg.method
    out = Path(results) / method
    counts = {"fitted": 0, "failed": 0, "skipped": 0}
    for outcome in fit_recording(ds, recording, ds.frames(recording), cfg, _MODEL, out=out, resume=True):
        counts[outcome.status] += 1
    return method, recording, counts, time.time() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--results", required=True)
    ap.add_argument("--methods", default="smplify-d,prox-d,fz-tsv",
                    help="method names or config .toml paths (results go to OUT/<the config's method>)")
    ap.add_argument("--recordings", default=None, help="comma separated (default: all)")
    ap.add_argument("--every", type=int, default=1, help="keep every N-th recording")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], help="config override for every method")
    args = ap.parse_args()

    from tqdm import tqdm

    from core.body import load_body_model
    from core.cli import main as fz
    from core.data import ProxDataset
    from core.fit.api import write_run_json
    from core.fit.config import load_config

    ds = ProxDataset(args.data)
    recs = args.recordings.split(",") if args.recordings else ds.recordings()[:: max(1, args.every)]
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    tasks = [(m, r) for r in recs for m in methods]
    # each method's run.json (config, versions, recordings) is written here, before the workers start
    model = load_body_model("anny")
    for m in methods:
        cfg = load_config(m, args.set)
        out = Path(args.results) / cfg.method
        out.mkdir(parents=True, exist_ok=True)
        for r in recs:
            write_run_json(out, cfg, model, args.data, r, list(args.set))
    bar = tqdm(total=len(tasks), desc="fits", unit="recording")
    totals = {}
    with ProcessPoolExecutor(max_workers=max(1, args.jobs), initializer=_init_worker) as pool:
        futures = [pool.submit(_fit_task, args.data, args.results, m, r, args.set) for m, r in tasks]
        for fut in as_completed(futures):
            method, rec, counts, secs = fut.result()
            t = totals.setdefault(method, {"fitted": 0, "failed": 0, "skipped": 0, "seconds": 0.0})
            for k, v in counts.items():
                t[k] += v
            t["seconds"] += secs
            bar.update(1)
    bar.close()
    for m, t in totals.items():
        print(f"{m}: {t['fitted']} fitted, {t['failed']} failed, {t['skipped']} skipped, {t['seconds']:.0f} s of work",
              file=sys.stderr)
    rc = fz(["eval", "--data", args.data, "--results", args.results, "--no-progress"])
    report = Path(args.results) / "eval" / "report.md"
    if report.is_file():
        print(report.read_text())
    return rc


if __name__ == "__main__":
    sys.exit(main())
