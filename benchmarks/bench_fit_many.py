"""Frames per second of ``fz fit-many`` with 1 and 2 workers against the sequential ``fz fit``
loop, and the Dask scheduler's overhead per task.

    .venv/bin/python benchmarks/bench_fit_many.py --out out/bench_fit_many
        [--method smplify-d] [--recordings-per-type 2] [--set KEY=VALUE ...]

1. data: ``fz synth --preset benchmark --recordings-per-type N`` (the benchmark preset's mix of
   sequences, single frames and occluders, with fewer recordings), written once into OUT/data;
2. the sequential loop: one ``fz fit`` command per recording, one after another (what a shell
   loop does: each command starts Python and loads the body model);
3. ``fz fit-many --workers 0`` (the same tasks in one process, no Dask), ``--workers 1`` and
   ``--workers 2`` (one command each, the local cluster's start included), every result compared
   with the loop's (identical meshes expected: same fits, same order inside a recording);
4. the scheduler: the round trip of a no-op task on a 2-worker local cluster, one at a time
   (latency) and 200 at once (throughput).

Prints a markdown table (and writes it to OUT/report.md). Every run fits from scratch.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _fz(*args) -> float:
    """Run ``python -m core.cli ARGS`` in a child process; its wall time in seconds."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "core.cli", *map(str, args)], cwd=ROOT, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"bench_fit_many: `fz {' '.join(map(str, args))}` failed:\n{proc.stderr[-3000:]}")
    return dt


def _frames(folder: Path) -> list[Path]:
    return sorted(folder.glob("*/meshes/*/000.ply"))


def _same(a: Path, b: Path) -> tuple[int, int]:
    """(identical meshes, meshes) of results folder ``a`` against ``b``."""
    ma = _frames(a)
    same = sum(1 for m in ma if (b / m.relative_to(a)).is_file() and m.read_bytes() == (b / m.relative_to(a)).read_bytes())
    return same, len(ma)


def scheduler_overhead(n: int = 200) -> dict:
    """Seconds per no-op task: one at a time (latency) and ``n`` submitted at once (throughput)."""
    from distributed import Client, LocalCluster

    from core.fit.distributed import noop

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl, Client(cl) as c:
        c.submit(noop, -1, pure=False).result()  # warm
        t0 = time.perf_counter()
        for i in range(50):
            c.submit(noop, i, pure=False).result()
        latency = (time.perf_counter() - t0) / 50
        t0 = time.perf_counter()
        c.gather([c.submit(noop, i, pure=False) for i in range(n)])
        throughput = (time.perf_counter() - t0) / n
    return {"latency_s": latency, "throughput_s": throughput}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/bench_fit_many")
    ap.add_argument("--method", default="smplify-d")
    ap.add_argument("--recordings-per-type", type=int, default=2)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--set", action="append", default=[], help="config override for every fit")
    args = ap.parse_args()

    from core.data import ProxDataset

    out = Path(args.out)
    data = out / "data"
    if not (data / "synth.json").is_file():
        _fz("synth", "--preset", "benchmark", "--recordings-per-type", args.recordings_per_type, "--seed", args.seed,
            "--no-previews", "--out", data, "--overwrite")
    ds = ProxDataset(data)
    recs = ds.recordings()
    n_frames = sum(len(ds.frames(r)) for r in recs)
    sets = [a for s in args.set for a in ("--set", s)]
    for d in ("seq", "w0", "w1", "w2"):
        shutil.rmtree(out / d, ignore_errors=True)

    print(f"bench_fit_many: {len(recs)} recordings, {n_frames} frames, {args.method}", file=sys.stderr)
    seq = sum(_fz("fit", "--data", data, "--recording", r, "--method", args.method, "--out", out / "seq" / args.method,
                  *sets, "--no-progress") for r in recs)
    rows = [("sequential `fz fit` loop", 1, seq)]
    for w in (0, 1, 2):
        dt = _fz("fit-many", "--data", data, "--method", args.method, "--out", out / f"w{w}", "--workers", w, *sets,
                 "--no-progress")
        rows.append((f"`fz fit-many --workers {w}`", w, dt))
    same = {w: _same(out / f"w{w}" / args.method, out / "seq" / args.method) for w in (0, 1, 2)}
    over = scheduler_overhead()

    lines = [f"{len(recs)} recordings, {n_frames} frames, method {args.method}"
             + (f" ({', '.join(args.set)})" if args.set else "") + f", {os.cpu_count()} cores",
             "", "| run | worker processes | wall s | frames/s | speed-up vs the loop | speed-up vs one process "
             "| efficiency (vs one process, per worker) |", "|---|---|---|---|---|---|---|"]
    one = rows[1][2]  # fit-many --workers 0: the same tasks in one process, no Dask
    for name, w, dt in rows:
        n = max(w, 1)
        lines.append(f"| {name} | {w} | {dt:.1f} | {n_frames / dt:.3f} | {seq / dt:.2f} | {one / dt:.2f} "
                     f"| {one / dt / n * 100:.0f} % |")
    lines += ["", "`--workers 0`: no Dask, the tasks one after another in the command's own process; "
              "every command's wall time includes Python's start and loading the body model (per process).",
              "", "identical meshes vs the loop: " + ", ".join(f"{w} worker(s) {same[w][0]}/{same[w][1]}" for w in (0, 1, 2)),
              f"scheduler overhead per no-op task (2-worker local cluster): {over['latency_s'] * 1e3:.1f} ms one at a "
              f"time, {over['throughput_s'] * 1e3:.2f} ms each with 200 at once"]
    report = "\n".join(lines) + "\n"
    print(report)
    (out / "report.md").write_text(report)
    (out / "report.json").write_text(json.dumps({"rows": rows, "same": same, "overhead": over,
                                                 "frames": n_frames, "recordings": len(recs)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
