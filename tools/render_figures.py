"""Render the README's figures headless from the demo data, through the extension's own operators:

    .venv/bin/python tools/render_figures.py [--out docs] [--work /tmp/fz_figures] [--samples 16]

Generates one booth recording of ``fz demo``'s synthetic data (seed 7, one frame), then, with the
bpy module and the extension registered from this folder (``batch_fit.enable_extension``):
Import Scene, Import Frame, Compare Methods (the preferences' "fast" quality), Render Figure ->
``<out>/figure_compare.png``; Compute Regions around ours' body, Render Figure with the regions
-> ``<out>/figure_regions.png``. Cycles on the CPU, 320-pixel cells.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def demo_data(root: Path) -> tuple[str, str]:
    """(data root, recording): the demo preset's booth recording, one frame."""
    from core.synth.generate import PRESETS, generate

    cfg = dataclasses.replace(PRESETS["demo"], seed=7, scene_types=("booth",), recordings_per_type=1,
                              frames_per_recording=1, previews=False)
    rows = generate(root, cfg, progress=False, overwrite=True)
    return str(root), rows[0]["recording"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs"))
    ap.add_argument("--work", default="")
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--cell-width", type=int, default=320)
    args = ap.parse_args(argv)
    work = Path(args.work or tempfile.mkdtemp(prefix="fz_figures_"))
    t0 = time.monotonic()
    data, rec = demo_data(work / "data")
    print(f"demo data {data} ({rec}) in {time.monotonic() - t0:.0f} s", file=sys.stderr)

    import os

    os.environ.setdefault("BLENDER_USER_RESOURCES", str(work / "blender_user"))  # not ~/.config/blender
    os.environ.setdefault("FZ_CACHE_DIR", str(Path.home() / ".cache" / "fz_fit"))  # the engine's usual cache
    import bpy

    import batch_fit

    repo = batch_fit.enable_extension(work)
    try:
        bpy.ops.wm.read_homefile(use_empty=True)
        prefs = bpy.context.preferences.addons[batch_fit.MODULE].preferences
        prefs.quality = "fast"
        scene = bpy.context.scene
        p = scene.fz_fit
        p.data_root, p.recording, p.frames = data, rec, "0"
        scene.frame_set(1)
        bpy.ops.fz.import_scene()
        bpy.ops.fz.import_frame()
        t1 = time.monotonic()
        bpy.ops.fz.compare_methods()
        print(f"compare methods: {time.monotonic() - t1:.0f} s", file=sys.stderr)
        out = Path(args.out)
        t1 = time.monotonic()
        bpy.ops.fz.render_figure(filepath=str(out / "figure_compare.png"), cell_width=args.cell_width,
                                 samples=args.samples)
        print(f"figure_compare.png: {time.monotonic() - t1:.0f} s", file=sys.stderr)
        ours = next(o for o in scene.objects if o.get("fz_kind") == "body" and o.get("fz_method") == "ours")
        bpy.context.view_layer.objects.active = ours
        bpy.ops.fz.compute_regions()
        t1 = time.monotonic()
        bpy.ops.fz.render_figure(filepath=str(out / "figure_regions.png"), cell_width=args.cell_width,
                                 samples=args.samples, regions=True)
        print(f"figure_regions.png: {time.monotonic() - t1:.0f} s", file=sys.stderr)
    finally:
        batch_fit.disable_extension(repo)
    print(f"done in {time.monotonic() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
