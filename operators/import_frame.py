"""``fz.import_frame``: the body scan of the selected frame(s) as point clouds, world frame.

For each frame the scene settings select (``0``, ``start:stop:step`` or names; the operator's
``frames`` overrides them): one object ``<recording> <frame>`` in the collection ``FZ <recording>``,
a mesh with one vertex per scan point (``Frame.scan_world``, in order) and the points' colours in
the ``Col`` attribute, shown and rendered as points through a geometry-nodes modifier, and keyed visible at its own
Blender frame (index + 1) only, so that playing the recording shows one scan at a time.

A frame that cannot be loaded or has an empty scan is skipped with a warning when several frames
are imported; with one frame (or when none loads) the operator fails and builds nothing.
"""
from __future__ import annotations

import bpy
from bpy.props import StringProperty

from ..fz_blender_addon import common, convert
from ..fz_blender_addon.properties import scene_props

SCAN_MATERIAL = "FZ scan"
SCAN_COLOR = (1.0, 0.75, 0.80)  # PROX's default scan colour, for the solid view


def scan_object_name(recording: str, frame: str) -> str:
    return f"{recording} {frame}"


class FZ_OT_import_frame(bpy.types.Operator):
    """Import the body scan of the selected frame(s) as point clouds in the world frame"""

    bl_idname = "fz.import_frame"
    bl_label = "Import Frame"
    bl_options = {"REGISTER", "UNDO"}

    frames: StringProperty(
        name="Frames", default="", options={"SKIP_SAVE"},
        description="Frames to import (0, start:stop:step or names); empty: the scene's FZ Fit setting")

    @classmethod
    def poll(cls, context):
        return common.object_mode_poll(context)

    def execute(self, context):
        return common.run_reporting(self, lambda: self._run(context))

    def _load(self, context, props):
        from ..core.errors import FZError

        ds = common.open_dataset(props.data_root)
        rec = common.require_recording(props)
        names = ds.select(rec, self.frames.strip() or props.frames)
        loaded, problems = [], []
        wm = context.window_manager
        wm.progress_begin(0, len(names))
        try:
            for i, name in enumerate(names):
                try:
                    frame = ds.load_frame(rec, name)
                except (FZError, OSError) as e:
                    problems.append(e)
                    continue
                finally:
                    wm.progress_update(i + 1)
                if len(frame.scan_world) == 0:
                    flags = ", ".join(frame.flags) or "no body points"
                    problems.append(FZError(f"{ds.mask_path(rec, name)}: the body scan is empty ({flags})"))
                    continue
                loaded.append((name, frame.scan_world, frame.scan_colors, list(frame.flags), frame.index))
                del frame  # keep only the scan: images of long ranges add up
        finally:
            wm.progress_end()
        if not loaded:
            if len(problems) == 1:
                raise problems[0]
            raise FZError(f"none of the {len(names)} selected frames of {rec} could be imported; "
                          f"the first: {problems[0]}")
        return rec, ds.scene_name(rec), loaded, problems

    def _run(self, context):
        props = scene_props(context)
        rec, scene_name, loaded, problems = self._load(context, props)

        with convert.Builder(context.scene) as b:
            coll_name = f"FZ {rec}"
            coll = convert.find_collection(context.scene, coll_name)
            if coll is None:
                coll = convert.new_collection(b, coll_name)
                coll["fz_recording"] = rec
                b.link_collection(coll)
            mat = convert.material(b, SCAN_MATERIAL, SCAN_COLOR, color_attribute=convert.SCAN_COLOR_ATTRIBUTE)
            for name, points, colors, flags, index in loaded:
                obj = convert.point_cloud_object(b, scan_object_name(rec, name), points, colors, mat)
                obj["fz_recording"] = rec
                obj["fz_frame"] = name
                obj["fz_frame_index"] = int(index)
                obj["fz_scene"] = scene_name
                obj["fz_flags"] = ",".join(flags)
                convert.key_visible_at(b, obj, int(index) + 1)  # Blender frame = index + 1, as the bodies
                b.link_object(obj, coll)

        first = min(index for *_, index in loaded) + 1
        if not any(index + 1 == context.scene.frame_current for *_, index in loaded):
            context.scene.frame_set(first)  # a scan shows at its own frame: go where one does
        for e in problems:
            self.report({"WARNING"}, f"skipped: {e}")
        points = sum(len(p) for _, p, *_ in loaded)
        self.report({"INFO"}, f"Imported {len(loaded)} scan(s) of {rec} ({points} points)")
        return {"FINISHED"}
