"""Is a difference between two methods more than fit-to-fit noise? Paired per-frame differences
with a bootstrap confidence interval, from ``fz eval``'s ``per_frame.csv``.

    .venv/bin/python benchmarks/paired_compare.py A B --csv OUT/eval/per_frame.csv [--csv ...]
        [--metrics jpe,v2v,nc,vnc] [--boot 5000]

For each csv (one evaluated set) and for all of them pooled: the mean of A - B over the frames
both methods fitted, its 95 % bootstrap interval (frames resampled), the median difference and
how many frames moved by more than 50 mm (JPE / V2V). The fits are chaotic -- a float rounding
can move a fit by centimetres -- so a few frames that fall into another local minimum dominate
the means; an interval that contains 0 means the sets cannot tell A from B. NC / VNC are in
points (%).
"""
import argparse
import csv

import numpy as np

SCALE = {"nc": 100.0, "vnc": 100.0}   # per_frame.csv has fractions; report points


def load(path: str) -> dict:
    """(method, recording, frame) -> row, successfully fitted frames only."""
    with open(path, newline="") as f:
        return {(r["method"], r["recording"], r["frame"]): r for r in csv.DictReader(f) if r.get("jpe")}


def differences(rows: dict, a: str, b: str, metric: str) -> np.ndarray:
    keys = sorted({k[1:] for k in rows if k[0] == a} & {k[1:] for k in rows if k[0] == b})
    s = SCALE.get(metric, 1.0)
    # a frame without the metric (e.g. PM where the scan is empty) is left out for that metric
    keys = [k for k in keys if rows[(a,) + k].get(metric) not in (None, "") and rows[(b,) + k].get(metric) not in (None, "")]
    return np.array([s * (float(rows[(a,) + k][metric]) - float(rows[(b,) + k][metric])) for k in keys])


def summary(d: np.ndarray, rng, boot: int) -> str:
    if len(d) == 0:
        return "no common frames"
    means = rng.choice(d, (boot, len(d))).mean(1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return (f"{d.mean():+.2f} (95 % CI {lo:+.2f} .. {hi:+.2f}), median {np.median(d):+.2f}, "
            f"n = {len(d)}, |diff| > 50: {int((np.abs(d) > 50).sum())}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--csv", action="append", required=True, help="an fz eval per_frame.csv (repeat for more sets)")
    ap.add_argument("--metrics", default="jpe,v2v,nc,vnc")
    ap.add_argument("--boot", type=int, default=5000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    sets = [(p, load(p)) for p in args.csv]
    for m in [x.strip() for x in args.metrics.split(",") if x.strip()]:
        print(f"{m}: {args.a} - {args.b}")
        pooled = []
        for path, rows in sets:
            d = differences(rows, args.a, args.b, m)
            pooled.append(d)
            print(f"  {path}: {summary(d, rng, args.boot)}")
        if len(sets) > 1:
            print(f"  pooled: {summary(np.concatenate(pooled), rng, args.boot)}")


if __name__ == "__main__":
    main()
