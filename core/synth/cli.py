"""``fz synth --preset {demo,benchmark} --out DIR [--seed N] ...``"""
from __future__ import annotations

import dataclasses


def register(p):
    from .generate import PRESETS

    p.add_argument("--preset", choices=sorted(PRESETS), default="demo", help="demo: seconds; benchmark: hundreds of frames")
    p.add_argument("--out", required=True, help="output folder (PROX layout)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the preset's)")
    p.add_argument("--recordings-per-type", type=int, help="recordings per scene type")
    p.add_argument("--frames", type=int, help="frames per recording (sequences)")
    p.add_argument("--scene-types", help="comma-separated subset of booth,chair,sofa,bed")
    p.add_argument("--depth-noise", type=float, help="0 = ideal depth, 1 = Kinect-like")
    p.add_argument("--mask-noise", type=float, help="0 = exact body mask, 1 = realistic errors")
    p.add_argument("--keypoint-noise", type=float, help="0 = exact keypoints, 1 = OpenPose-like")
    p.add_argument("--occluder-prob", type=float, help="probability of an extra occluder per recording")
    p.add_argument("--no-previews", action="store_true", help="skip the preview images")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty output folder")


def run(args):
    from .generate import PRESETS, counts_table, generate

    cfg = PRESETS[args.preset]
    changes = {}
    for arg, fieldname in [("seed", "seed"), ("recordings_per_type", "recordings_per_type"), ("frames", "frames_per_recording"),
                           ("depth_noise", "depth_noise"), ("mask_noise", "mask_noise"), ("keypoint_noise", "keypoint_noise"),
                           ("occluder_prob", "occluder_prob")]:
        if getattr(args, arg) is not None:
            changes[fieldname] = getattr(args, arg)
    if args.scene_types:
        changes["scene_types"] = tuple(s.strip() for s in args.scene_types.split(","))
    if args.no_previews:
        changes["previews"] = False
    cfg = dataclasses.replace(cfg, **changes)
    import time

    t0 = time.time()
    rows = generate(args.out, cfg, overwrite=args.overwrite)
    dt = time.time() - t0
    print(counts_table(rows))
    print(f"fz synth: wrote {len(rows)} frames to {args.out} in {dt:.1f} s ({len(rows) / dt:.2f} frames/s)")
    return 0
