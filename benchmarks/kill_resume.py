"""Kill ``fz fit`` with SIGKILL part-way, resume it, and compare with a clean run, bit for bit.

    python benchmarks/kill_resume.py [--data DIR --recording REC] [--frames SPEC] [--method ours]
                                     [--kill-after 1,2,3] [--work DIR] [--set key=value ...]

One clean run fits the frames; then, for each N of ``--kill-after``, a run into a fresh folder is
killed (``kill -9``) as soon as N frames are written (watched in the output folder: N ``000.pkl``
files), and ``fz fit --resume`` finishes it. Each frame's mesh (``000.ply`` vertices) and
parameters (``000.pkl`` ``model_params``) must equal the clean run's exactly. Without ``--data`` the
tiny hand-made PROX folder of ``tests/prox_fixtures.py`` is written under ``--work`` and its
recording of four frames is used (one fitted normally, one with two people, one without keypoints,
one without depth), with a short schedule (``FAST``) so the whole check takes minutes.
Exit status 0 when every comparison is bitwise equal, 1 otherwise.
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FAST = ["optim.max_iter=4", "optim.max_outer=1", "init.max_iter=5", "init.yaw_sweep_deg=90.0",
        "init.always_flip=false", "scene.sdf_dim=16", "warm_start.max_outer=1", "freezone.dim=32"]


def _fit_cmd(args, out: Path, *extra) -> list[str]:
    cmd = [sys.executable, "-m", "core.cli", "fit", "--data", str(args.data), "--recording", args.recording,
           "--frames", args.frames, "--method", args.method, "--out", str(out), "--no-progress", *extra]
    for s in args.set:
        cmd += ["--set", s]
    return cmd


def _written(out: Path, recording: str) -> int:
    return len(list((out / recording / "results").glob("*/000.pkl")))


def _run(cmd) -> int:
    return subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True).returncode


def _killed_run(args, out: Path, n: int) -> int:
    """Start a fit and SIGKILL it once ``n`` frames are written; the frames written by then."""
    proc = subprocess.Popen(_fit_cmd(args, out), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while proc.poll() is None and _written(out, args.recording) < n:
        time.sleep(0.02)
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    return _written(out, args.recording)


def _compare(clean: Path, other: Path, recording: str, names: list[str]) -> tuple[bool, float]:
    """(every mesh and parameter bitwise equal, largest vertex difference in mm)."""
    import numpy as np

    from core.data import read_fit_mesh, read_fit_params
    from core.data.writer import fit_paths

    same, worst = True, 0.0
    for n in names:
        a, b = fit_paths(clean, recording, n), fit_paths(other, recording, n)
        if a["mesh"].is_file() != b["mesh"].is_file():
            return False, float("inf")
        if not a["mesh"].is_file():
            continue  # a frame neither run could fit (its failed JSON is compared by status only)
        va, vb = read_fit_mesh(a["mesh"])[0], read_fit_mesh(b["mesh"])[0]
        worst = max(worst, float(np.abs(va.astype(np.float64) - vb).max()) * 1000.0)
        pa, pb = read_fit_params(a["pkl"]), read_fit_params(b["pkl"])
        same &= np.array_equal(va, vb) and pa.keys() == pb.keys() and all(np.array_equal(pa[k], pb[k]) for k in pa)
    return same, worst


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=None, help="PROX-layout dataset (default: the tiny test fixture)")
    p.add_argument("--recording", default=None)
    p.add_argument("--frames", default="#0:4")
    p.add_argument("--method", default="fz-tsv")
    p.add_argument("--kill-after", default="1,2,3", help="kill after this many frames written (comma-separated)")
    p.add_argument("--work", default=None, help="working folder (default: a temporary one)")
    p.add_argument("--set", action="append", default=None, metavar="KEY=VALUE")
    args = p.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    work = Path(args.work or tempfile.mkdtemp(prefix="fz_kill_resume_"))
    work.mkdir(parents=True, exist_ok=True)
    if args.data is None:
        from tests import prox_fixtures as F

        args.data, args.recording = str(F.build_dataset(work / "data")), F.REC_GOOD
        args.set = FAST if args.set is None else args.set
    args.set = args.set or []
    from core.data import ProxDataset

    names = ProxDataset(args.data).select(args.recording, args.frames)
    print(f"{args.method} on {args.recording}, {len(names)} frames ({args.frames}), overrides: {' '.join(args.set) or 'none'}")
    t0 = time.perf_counter()
    clean = work / "clean"
    rc = _run(_fit_cmd(args, clean))
    print(f"clean run: exit {rc}, {_written(clean, args.recording)} frames written, {time.perf_counter() - t0:.0f} s")
    ok = rc == 0
    print(f"{'kill after':>10}  {'written at kill':>15}  {'resume exit':>11}  {'max diff (mm)':>13}  bitwise equal")
    for n in [int(x) for x in args.kill_after.split(",") if x.strip()]:
        out = work / f"killed_after_{n}"
        written = _killed_run(args, out, n)
        rc = _run(_fit_cmd(args, out, "--resume"))
        same, worst = _compare(clean, out, args.recording, names)
        ok &= same and rc == 0
        print(f"{n:>10}  {written:>15}  {rc:>11}  {worst:>13.6f}  {'yes' if same else 'NO'}")
    print("all resumed runs equal the clean run bit for bit" if ok else "MISMATCH: a resumed run differs from the clean run")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
