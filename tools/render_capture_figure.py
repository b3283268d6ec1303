"""The picture of "Fit your own capture" (docs/capture_result.png): a synthetic recording written
as a plain capture (colour, depth, intrinsics only), imported with ``fz capture import`` (the
MediaPipe detector, the room built from the capture), fitted with ``fz fit``, and one frame drawn
as ``fz eval --worst`` draws frames (colour + detected keypoints, scan + fitted body, top view).

    .venv/bin/python tools/render_capture_figure.py [--out docs/capture_result.png] [--seed 3]
        [--scene-type chair] [--method fz-tsv]
"""
import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="docs/capture_result.png")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--scene-type", default="chair")
    ap.add_argument("--method", default="fz-tsv")
    args = ap.parse_args()

    from core.body import load_body_model
    from core.capture.choose_detector import load_detector
    from core.capture.importer import import_capture
    from core.capture.prox_export import export_plain
    from core.cli import main as fz
    from core.data.atomic import atomic_write_bytes
    from core.data.prox import ProxDataset
    from core.evaluation.worst_frames import render_frame
    from core.synth.generate import PRESETS, generate

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        cfg = dataclasses.replace(PRESETS["demo"], seed=args.seed, scene_types=(args.scene_type,),
                                  recordings_per_type=1, frames_per_recording=1, previews=False)
        generate(root / "synth", cfg, model=load_body_model("anny"), progress=False)
        rec = ProxDataset(root / "synth").recordings()[0]
        export_plain(root / "synth", rec, root / "plain")
        report = import_capture(root / "plain", root / "data", load_detector("mediapipe"))
        rc = fz(["fit", "--data", str(root / "data"), "--recording", report.recording, "--method", args.method,
                 "--out", str(root / "fit" / args.method), "--no-progress"])
        if rc != 0:
            return rc
        data = ProxDataset(root / "data")
        row = {"method": args.method, "recording": report.recording, "frame": data.frames(report.recording)[0],
               "status": "ok", "flags": ""}
        png, _ = render_frame(data, row, root / "fit", rank=1, method=args.method)
        atomic_write_bytes(Path(args.out), png)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
