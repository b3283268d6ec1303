"""Fit every recording of a PROX-layout set with several methods, then print ``fz eval``'s tables.

    .venv/bin/python benchmarks/eval_benchmark.py --data DATA --results OUT
        [--methods smplify-d,prox-d,fz-tsv] [--recordings A,B | --every N] [--jobs 2] [--set KEY=VALUE ...]

The fits are one ``fz fit-many`` job (core.fit.distributed): one (method, recording) per task on
a local Dask cluster of ``--jobs`` single-threaded worker processes (each loads the body model
once; two jobs use both cores of a 2-core machine; ``--jobs 0``: in this process, no Dask).
Results go to ``OUT/<method>/`` in the layout of ``fz fit`` and are resumable: a rerun skips
finished frames, so an interrupted evaluation goes on where it stopped. Then ``fz eval --data
DATA --results OUT`` writes ``OUT/eval/report.md`` (+ CSVs, plot) and the overall table is printed.
``--every N`` keeps every N-th recording (a quicker, still mixed subset).
"""
import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--results", required=True)
    ap.add_argument("--methods", default="smplify-d,prox-d,fz-tsv",
                    help="method names or config .toml paths (results go to OUT/<the config's method>)")
    ap.add_argument("--recordings", default=None, help="comma separated (default: all)")
    ap.add_argument("--every", type=int, default=1, help="keep every N-th recording")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (0: no Dask, this process)")
    ap.add_argument("--set", action="append", default=[], help="config override for every method")
    args = ap.parse_args()

    from core.cli import main as fz
    from core.data import ProxDataset

    ds = ProxDataset(args.data)
    recs = args.recordings.split(",") if args.recordings else ds.recordings()[:: max(1, args.every)]
    rc = fz(["fit-many", "--data", args.data, "--method", args.methods, "--out", args.results,
             "--recordings", ",".join(recs), "--workers", str(max(0, args.jobs)), "--resume",
             *[a for s in args.set for a in ("--set", s)]])
    if rc not in (0, 3):  # 3: some frames failed (each has its metrics JSON); the tables count them
        return rc
    rc = fz(["eval", "--data", args.data, "--results", args.results, "--no-progress"])
    report = Path(args.results) / "eval" / "report.md"
    if report.is_file():
        print(report.read_text())
    return rc


if __name__ == "__main__":
    sys.exit(main())
