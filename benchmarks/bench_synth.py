"""Synthetic data generation speed: frames per second, and where the time goes.

    .venv/bin/python benchmarks/bench_synth.py [--recordings-per-type 1] [--frames 3]

Generates a small set (all four scene types) into a temporary folder, three times, and prints
the median frames per second. A benchmark, not a test.
"""
import argparse
import dataclasses
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from core.body import load_body_model  # noqa: E402
from core.synth.generate import PRESETS, generate  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--recordings-per-type", type=int, default=1)
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    model = load_body_model("anny")
    cfg = dataclasses.replace(PRESETS["benchmark"], recordings_per_type=args.recordings_per_type,
                              frames_per_recording=args.frames, single_frame_fraction=0.0, previews=False)
    fps, sizes = [], []
    for r in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            rows = generate(Path(tmp) / "set", dataclasses.replace(cfg, seed=100 + r), model=model, progress=False)
            dt = time.perf_counter() - t0
            fps.append(len(rows) / dt)
            sizes.append(len(rows))
    print(f"| frames per run | median frames/s | min | max |\n|---|---|---|---|\n"
          f"| {statistics.median(sizes)} | {statistics.median(fps):.2f} | {min(fps):.2f} | {max(fps):.2f} |")
    print("(each recording also computes its 128^3 scene SDF; per frame: depth 512x424 + colour 480x270 ray casts, "
          "keypoints, visible ratio, PNG/JPG encoding)")


if __name__ == "__main__":
    main()
