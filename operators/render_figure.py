"""``fz.render_figure``: a PNG grid comparing the fitted bodies of the current frame.

For each method with a fitted body at the current frame (ours, PROX-D, SMPLify-D, then any
other; the newest body of each method, the active one preferred): a Cycles CPU render through
the Kinect colour camera, composited over the colour image, and a side view; with the colour
image and a legend (recording, frame, NC, VNC, PM, time per method). Cells of 320 x 180 by
default, 16 samples. Rendered one cell per step (``fz_blender_addon.figure``), so the
interface stays alive; every render setting is restored afterwards. The PNG goes to the
operator's ``filepath`` or the panel's figure path, and is loaded as the image "FZ figure".
"""
from __future__ import annotations

import os

import bpy
from bpy.props import BoolProperty, IntProperty, StringProperty

from ..fz_blender_addon import common, rig_builder
from .job_operator import JobOperator

IMAGE_NAME = "FZ figure"
LAST: dict = {}  # the last figure's FigureResult fields (path, boxes, coverage): for scripts and tests


def figure_bodies(scene, recording: str, frame_number: int, active=None) -> list:
    """[(method, body)] with a fit at ``frame_number``: one per method, in the methods' order."""
    from ..core.fit.config import COMPARED

    found: dict = {}
    for body in rig_builder.bodies(scene, recording):
        if rig_builder.frame_slot(body, frame_number) is None:
            continue
        found.setdefault(body.get("fz_method", "?"), []).append(body)
    active = rig_builder.body_of(active)
    out = []
    order = [m for m in COMPARED if m in found] + sorted(m for m in found if m not in COMPARED)
    for m in order:
        cands = found[m]
        out.append((m, active if active in cands else cands[-1]))
    return out


def resolve_path(path: str, default_name: str) -> str:
    path = common.output_path(path.strip()) if path and path.strip() else default_name
    path = os.path.abspath(path)
    if os.path.isdir(path) or path.endswith(os.sep):
        path = os.path.join(path, default_name)
    if not path.lower().endswith(".png"):
        path += ".png"
    return path


class FZ_OT_render_figure(JobOperator, bpy.types.Operator):
    """Render a PNG figure: the colour image, and per method the fit through the Kinect camera and from the side (Cycles, CPU)"""

    bl_idname = "fz.render_figure"
    bl_label = "Render Figure"
    bl_options = {"REGISTER"}

    filepath: StringProperty(name="File", subtype="FILE_PATH", default="", options={"SKIP_SAVE"},
                             description="PNG to write; empty: the panel's figure path")
    frame: StringProperty(name="Frame", default="", options={"SKIP_SAVE"},
                          description="Frame (a name or an index); empty: the one at the current frame")
    cell_width: IntProperty(name="Cell width", default=320, min=64, max=1920,
                            description="Width of each rendered cell in pixels (height from the camera's aspect)")
    samples: IntProperty(name="Samples", default=16, min=1, max=4096, description="Cycles samples per render")
    regions: BoolProperty(name="Regions", default=False,
                          description="Show the frame's free zone and shadow volume (Compute Regions) in the side views")

    def make_steps(self, context):
        from ..core.errors import FZError
        from ..fz_blender_addon import figure

        props, ds, rec, name = common.frame_target(context, self.frame)
        number = rig_builder.blender_frame(ds.frames(rec).index(name))
        bodies = figure_bodies(context.scene, rec, number, context.active_object)
        if not bodies:
            raise FZError(f"no fitted body of {rec} at frame {number} ({name}): run Fit Body or Compare Methods first")
        path = resolve_path(self.filepath or props.figure_path, f"fz_figure_{rec}_{number}.png")
        self._path = path
        steps = figure.figure_steps(context, bodies, str(ds.root), rec, name, number, path,
                                    cell_width=self.cell_width, samples=self.samples, regions=self.regions)
        return f"Figure of {rec} frame {number}", steps

    def finish(self, context, result):
        LAST.clear()
        LAST.update(path=result.path, size=result.size, boxes=result.boxes, coverage=result.coverage,
                    seconds=result.seconds, warnings=list(result.warnings))
        img = bpy.data.images.get(IMAGE_NAME)
        try:
            if img is not None and bpy.path.abspath(img.filepath) == result.path:
                img.reload()
            else:
                img = bpy.data.images.load(result.path, check_existing=False)
                img.name = IMAGE_NAME
        except RuntimeError:
            pass  # only a convenience: the PNG is written
        for w in result.warnings:
            self.report({"WARNING"}, w)
        self.report({"INFO"}, f"Figure written to {result.path} ({result.size[0]} x {result.size[1]})")
        return {"FINISHED"}


CLASSES = (FZ_OT_render_figure,)
