"""Seconds per warm-started frame of ``fz fit``, for two source trees, in alternating runs.

    python benchmarks/warm_frame_cost.py --data DIR --recording REC --before TREE --after TREE
                                         [--method ours] [--rounds 2]

Each round fits the recording once with each tree (``TREE/.venv/bin/python -m core.cli fit``, the
method's default config) into a fresh folder; the warm-started frames' ``timings.total`` and the
time their first FZ stage waited for the zone built ahead (``timings.background_wait``, written
by trees that record it) are collected per tree and their medians printed. Alternating runs share
whatever else the machine is doing; a quiet machine gives comparable numbers.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--recording", required=True)
    p.add_argument("--before", required=True, help="source tree of the 'before' code (with its .venv)")
    p.add_argument("--after", required=True, help="source tree of the 'after' code (with its .venv)")
    p.add_argument("--method", default="fz-tsv")
    p.add_argument("--rounds", type=int, default=2)
    args = p.parse_args(argv)
    trees = {"before": Path(args.before), "after": Path(args.after)}
    warm = {k: [] for k in trees}
    waits = {k: [] for k in trees}
    walls = {k: [] for k in trees}
    for r in range(args.rounds):
        for name, tree in trees.items():
            out = Path(tempfile.mkdtemp(prefix="fz_warm_cost_")) / args.method
            t0 = time.perf_counter()
            rc = subprocess.run([str(tree / ".venv" / "bin" / "python"), "-m", "core.cli", "fit", "--data", args.data,
                                 "--recording", args.recording, "--method", args.method, "--out", str(out),
                                 "--no-progress"], cwd=tree, capture_output=True, text=True).returncode
            walls[name].append(time.perf_counter() - t0)
            for m in sorted((out / args.recording / "metrics").glob("*.json")):
                d = json.loads(m.read_text())
                if d.get("warm_started"):
                    warm[name].append(d["timings"]["total"])
                    waits[name].append(sum((d["timings"].get("background_wait") or {}).values()))
            print(f"round {r} {name}: exit {rc}, {walls[name][-1]:.0f} s wall", flush=True)
    for name in trees:
        if warm[name]:
            print(f"{name}: {len(warm[name])} warm frames, median {statistics.median(warm[name]):.3f} s/frame, "
                  f"median wait for the zone built ahead {statistics.median(waits[name]):.3f} s, "
                  f"median run wall {statistics.median(walls[name]):.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
