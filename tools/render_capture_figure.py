"""The picture of "Fit your own capture" (docs/capture_result.png): a synthetic recording written
as a plain capture and imported (``benchmarks/capture_accuracy.py: synthetic_capture``), fitted with ``fz fit``, and one frame drawn
as ``fz eval --worst`` draws frames (colour + detected keypoints, scan + fitted body, top view).

    .venv/bin/python tools/render_capture_figure.py [--out docs/capture_result.png] [--seed 3]
        [--scene-type chair] [--method fz-tsv]
"""
import argparse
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

    from benchmarks.capture_accuracy import synthetic_capture
    from core.cli import main as fz
    from core.data.atomic import atomic_write_bytes
    from core.data.prox import ProxDataset
    from core.evaluation.worst_frames import render_frame

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        _, report = synthetic_capture(root, args.seed, args.scene_type, frames=1)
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
