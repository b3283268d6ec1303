"""The same frames fitted two ways: from the synthetic data as written (OpenPose-like keypoints,
the true body mask, the true scene and cam2world), and from the plain capture of it (colour,
depth, intrinsics only) imported by ``fz capture import`` (MediaPipe keypoints and mask, the
room and floor from the capture). Prints JPE against the ground truth per frame.

    .venv/bin/python benchmarks/capture_accuracy.py [--frames 3] [--seed 3] [--method fz-tsv]

The imported world (floor z = 0 below the camera) is mapped onto the synthetic one through the
colour camera both share. A measurement, not a test (the test is tests/test_capture_e2e.py).
"""
import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from core.body import load_body_model  # noqa: E402
from core.capture.choose_detector import load_detector  # noqa: E402
from core.capture.importer import import_capture  # noqa: E402
from core.capture.prox_export import export_plain  # noqa: E402
from core.cli import main as fz  # noqa: E402
from core.data.prox import ProxDataset  # noqa: E402
from core.metrics import jpe  # noqa: E402
from core.synth.generate import PRESETS, generate  # noqa: E402


def _iou(a, b) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def synthetic_capture(root: Path, seed: int, scene_type: str, frames: int):
    """A one-recording synthetic set under ``root/synth``, written as a plain capture
    (``root/plain``: colour, depth, intrinsics) and imported by ``fz capture import`` with the
    MediaPipe detector and the room from the capture (``root/data``). Returns (the synthetic
    recording's name, the import's report)."""
    cfg = dataclasses.replace(PRESETS["demo"], seed=seed, scene_types=(scene_type,), recordings_per_type=1,
                              frames_per_recording=frames, previews=False)
    generate(root / "synth", cfg, model=load_body_model("anny"), progress=False)
    rec = ProxDataset(root / "synth").recordings()[0]
    export_plain(root / "synth", rec, root / "plain")
    return rec, import_capture(root / "plain", root / "data", load_detector("mediapipe"))


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--scene-type", default="chair")
    ap.add_argument("--method", default="fz-tsv")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rec, report = synthetic_capture(tmp, args.seed, args.scene_type, args.frames)
        synth = ProxDataset(tmp / "synth")
        data = ProxDataset(tmp / "data")
        for d, r, out in ((tmp / "synth", rec, tmp / "fit_synth"), (tmp / "data", report.recording, tmp / "fit_capture")):
            assert fz(["fit", "--data", str(d), "--recording", r, "--method", args.method, "--out", str(out),
                       "--no-progress"]) in (0, 3)
        true_c2w = synth.cam2world(synth.scene_name(rec))
        M = true_c2w @ np.linalg.inv(data.cam2world("Capture"))
        print(f"{args.method} on {rec} (fz synth seed {args.seed}, {args.scene_type}), {len(synth.frames(rec))} frames; "
              f"camera height {true_c2w[2, 3]:.3f} m true, {data.cam2world('Capture')[2, 3]:.3f} m found")
        print("| frame | JPE, synthetic keypoints + true scene (mm) | JPE, imported capture (mm) | "
              "keypoint error (px, median) | mask IoU |\n|---|---|---|---|---|")
        rows = []
        names = dict(zip(report.frames, synth.frames(rec)))
        for fi, fs in names.items():
            gt = synth.ground_truth(rec, fs)
            ms = json.loads((tmp / "fit_synth" / rec / "metrics" / f"{fs}.json").read_text())
            mc = json.loads((tmp / "fit_capture" / report.recording / "metrics" / f"{fi}.json").read_text())
            a = jpe(np.asarray(ms["body25_world"]), gt["body25_world"])
            pred = np.asarray(mc["body25_world"]) @ M[:3, :3].T + M[:3, 3]
            b = jpe(pred, gt["body25_world"])
            fsyn, fcap = synth.load_frame(rec, fs, with_color=False), data.load_frame(report.recording, fi, with_color=False)
            w2c = np.linalg.inv(true_c2w)
            j = gt["body25_world"] @ w2c[:3, :3].T + w2c[:3, 3]
            K = synth.calibration().color_intrinsics.K
            uv = j[:, :2] / j[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
            conf = fcap.keypoints[:, 2] > 0.3
            kerr = float(np.median(np.linalg.norm(fcap.keypoints[conf, :2] - uv[conf], axis=1)))
            rows.append((a, b))
            print(f"| {fi} | {a:.1f} | {b:.1f} | {kerr:.1f} | {_iou(fsyn.mask, fcap.mask):.2f} |")
        a, b = np.mean(rows, axis=0)
        print(f"| mean | {a:.1f} | {b:.1f} | | |")


if __name__ == "__main__":
    main()
