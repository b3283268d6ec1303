"""``fz capture import`` speed: seconds per frame for each step (read, detector, mask and depth
conversion, writing) and for the room, on a synthetic recording written out as a plain capture.

    .venv/bin/python benchmarks/bench_capture_import.py [--frames 8] [--seed 3] [--repeats 2]

Generates one synthetic chair recording (``core.synth``), exports its colour and depth as a plain
capture folder (1920x1080 colour PNG, 512x424 depth PNG in mm, Kinect v2-like intrinsics with
distortion), imports it with the MediaPipe detector and the room from the capture, and prints
the median over the repeats. A benchmark, not a test.
"""
import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from core.body import load_body_model  # noqa: E402
from core.capture.choose_detector import load_detector  # noqa: E402
from core.capture.importer import import_capture  # noqa: E402
from core.capture.prox_export import export_plain  # noqa: E402
from core.data.prox import ProxDataset  # noqa: E402
from core.synth.generate import PRESETS, generate  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cfg = dataclasses.replace(PRESETS["demo"], seed=args.seed, scene_types=("chair",), recordings_per_type=1,
                                  frames_per_recording=args.frames, sdf_dim=32, previews=False)
        generate(tmp / "synth", cfg, model=load_body_model("anny"), progress=False)
        rec = ProxDataset(tmp / "synth").recordings()[0]
        export_plain(tmp / "synth", rec, tmp / "plain")
        detector = load_detector("mediapipe")
        runs = []
        for r in range(args.repeats):
            report = import_capture(tmp / "plain", tmp / f"data{r}", detector)
            n = len(report.frames) + len(report.failed)
            runs.append({k: v for k, v in report.seconds.items()} | {"n": n, "ok": len(report.frames)})
    med = {k: statistics.median(run[k] for run in runs) for k in runs[0]}
    n = med["n"]
    print(f"fz capture import: {int(n)} frames ({int(med['ok'])} with a person found), median of {args.repeats} runs, "
          f"{os.cpu_count()} CPUs")
    print("| step | s/frame |\n|---|---|")
    for key, label in (("read", "read colour + depth"), ("detect", "detector (MediaPipe pose + segmentation)"),
                       ("convert", "undistort/resample colour + depth, mask refinement, person in depth"),
                       ("write", "encode + write jpg, 2 png, json, the keypoint picture")):
        print(f"| {label} | {med[key] / n:.3f} |")
    per = sum(med[k] for k in ("read", "detect", "convert", "write")) / n
    print(f"| **per frame** | **{per:.3f}** |")
    print(f"| room (once: far depth mesh, floor RANSAC), s | {med['room']:.2f} |")
    print(f"| total, s | {med['total']:.2f} |")


if __name__ == "__main__":
    main()
