"""``fz capture import SRC --out DATA [--scene capture|mesh|none] ...``: your own RGB-D capture
as a PROX-layout dataset (see docs/capture.md)."""
from __future__ import annotations

import sys


def register(p):
    sub = p.add_subparsers(dest="capture_command", metavar="ACTION", required=True)
    imp = sub.add_parser("import", help="a plain folder (color/, depth/, intrinsics.json), a Record3D .r3d or a "
                                        "RealSense .bag / .db3 -> a PROX-layout dataset",
                         description="Turn a plain capture folder (color/*.jpg|png, depth/*.png|npy|exr, intrinsics.json), "
                                     "a Record3D .r3d file or a RealSense .bag / .db3 recording "
                                     "into a PROX-layout dataset: keypoints and person mask by the built-in detector, "
                                     "the room from the capture's depth (or your mesh), the floor as z = 0.")
    imp.add_argument("src", help="the capture folder, or a .r3d / .bag / .db3 file")
    imp.add_argument("--out", required=True, help="the dataset folder to write (must be new or empty)")
    imp.add_argument("--scene", dest="scene_mode", choices=("capture", "mesh", "none"), default="capture",
                     help="the room: built from the capture's depth (default), your mesh (--scene-mesh), or none "
                          "(a floor only: fit with --method smplify-d)")
    imp.add_argument("--scene-mesh", help="a room mesh (.ply / .obj, metres, z up) to align to the first frame by ICP")
    imp.add_argument("--scene-name", default="Capture", help="the scene's name (letters and digits) [Capture]")
    imp.add_argument("--recording", help="the recording's name, <scene>_<digits>_<digits> [<scene>_00001_01]")
    imp.add_argument("--detector", default="mediapipe", help="the person detector [mediapipe]")
    imp.add_argument("--mesh-stride", type=int, default=2, help="depth pixels per room-mesh vertex along each axis [2]")
    imp.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")


def run(args):
    from tqdm import tqdm

    from .choose_detector import load_detector
    from .importer import import_capture

    if args.scene_mesh and args.scene_mode == "capture":
        args.scene_mode = "mesh"
    detector = load_detector(args.detector)
    bar = tqdm(total=None, desc="fz capture import", unit="frame", file=sys.stderr)

    def progress(i, n, message):
        bar.total = n
        bar.update(i - bar.n)

    try:
        report = import_capture(args.src, args.out, detector, scene=args.scene_name, recording=args.recording,
                                scene_mode=args.scene_mode, scene_mesh=args.scene_mesh, overwrite=args.overwrite,
                                progress=progress, mesh_stride=args.mesh_stride)
    finally:
        bar.close()
    for stem, why in sorted(report.failed.items()):
        print(f"fz capture import: {stem}: {why} (frame left out)", file=sys.stderr)
    for note in report.notes:
        print(f"fz capture import: {note}", file=sys.stderr)
    n = len(report.frames) + len(report.failed)
    per = report.seconds.get("total", 0.0) / max(n, 1)
    print(f"fz capture import: {len(report.frames)} of {n} frames imported into {args.out} as recording "
          f"{report.recording} ({per:.2f} s/frame); fit it with: fz fit --data {args.out} --recording {report.recording}")
    return 3 if report.failed else 0
