"""The "FZ Fit" tab of the 3D viewport's sidebar (N panel).

``FZ_PT_main`` holds the data settings (data root, recording, frames, method); sub-panels hold the
actions: Import, Fit (fit the current frame or the frame selection, compare the methods),
Regions and Figure (free zone / shadow volume with visibility toggles, the PNG figure),
Selected Body (follows the active object: the metrics of the fitted body it belongs to, mean
and at the current frame, and its export), Advanced (results root, config overrides).
"""
from __future__ import annotations

import bpy

from .preferences import get_preferences
from .properties import scene_props

CATEGORY = "FZ Fit"
# fit flags shown as a warning, with what to tell the user
WARNING_FLAGS = {"implausible": "body outside the human range: check this frame",
                 "unsupported": "body floats above or has sunk into the scene: check this frame"}


class _FZPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = CATEGORY


class FZ_PT_main(_FZPanel, bpy.types.Panel):
    bl_idname = "FZ_PT_main"
    bl_label = "FZ Fit"

    def draw(self, context):
        layout = self.layout
        props = scene_props(context)
        if props is None:
            layout.label(text="FZ Fit is not registered for this scene", icon="ERROR")
            return
        layout.use_property_split = True
        layout.use_property_decorate = False
        col = layout.column()
        col.prop(props, "data_root")
        col.prop(props, "recording")
        col.prop(props, "frames")
        col.prop(props, "method")
        prefs = get_preferences(context)
        if prefs is not None:
            body = "SMPL-X" if prefs.body_model == "smplx" else "Anny"
            layout.label(text=f"{body}, {prefs.quality}", icon="PREFERENCES")


def _has_data(props) -> bool:
    """The data root and the recording are set (the operators that read the recording can run)."""
    return props is not None and bool(props.data_root.strip()) and bool(props.recording.strip())


class FZ_PT_import(_FZPanel, bpy.types.Panel):
    bl_idname = "FZ_PT_import"
    bl_label = "Import"
    bl_parent_id = "FZ_PT_main"

    def draw(self, context):
        layout = self.layout
        has_data = _has_data(scene_props(context))
        col = layout.column(align=True)
        row = col.row(align=True)
        row.enabled = has_data
        row.operator("fz.import_scene", text="Import Scene", icon="SCENE_DATA")
        op = col.operator("fz.import_scene", text="Import Scene .ply...", icon="FILEBROWSER")
        op.use_file_browser = True
        row = col.row(align=True)
        row.enabled = has_data
        row.operator("fz.import_frame", text="Import Frame", icon="POINTCLOUD_DATA")
        col.operator("fz.import_capture", text="Import Capture...", icon="OUTLINER_OB_CAMERA")


def _job_status(layout) -> bool:
    """A line about the running job, if any; True when one runs."""
    from .jobs import active

    job = active()
    if job is None:
        return False
    done, total, text = job.last_progress
    box = layout.box()
    box.label(text=f"Running: {job.title}", icon="SORTTIME")
    if total:
        box.label(text=f"{done}/{total} {text}")
    box.label(text="Esc in the viewport cancels (fitted frames are kept)")
    return True


class FZ_PT_fit(_FZPanel, bpy.types.Panel):
    bl_idname = "FZ_PT_fit"
    bl_label = "Fit"
    bl_parent_id = "FZ_PT_main"

    def draw(self, context):
        layout = self.layout
        props = scene_props(context)
        _job_status(layout)
        col = layout.column(align=True)
        col.enabled = _has_data(props)
        col.label(text=f"Current frame: {context.scene.frame_current} (frame index {context.scene.frame_current - 1})")
        row = col.row(align=True)
        row.operator("fz.fit_body", text="Fit Body", icon="OUTLINER_OB_ARMATURE")
        row.operator("fz.fit_sequence", text="Fit Sequence", icon="SEQUENCE")
        col.separator()
        row = col.row(align=True)
        row.operator("fz.compare_methods", text="Compare Methods", icon="MOD_MASK")
        if props is not None:
            row.prop(props, "compare_offset", text="Offset")


class FZ_PT_analyse(_FZPanel, bpy.types.Panel):
    bl_idname = "FZ_PT_analyse"
    bl_label = "Regions and Figure"
    bl_parent_id = "FZ_PT_main"

    def draw(self, context):
        layout = self.layout
        props = scene_props(context)
        col = layout.column(align=True)
        col.enabled = _has_data(props)
        col.operator("fz.compute_regions", text="Compute Regions", icon="OUTLINER_OB_POINTCLOUD")
        if props is not None:
            row = col.row(align=True)
            row.prop(props, "show_free_zone", toggle=True, icon="HIDE_OFF" if props.show_free_zone else "HIDE_ON")
            row.prop(props, "show_shadow_volume", toggle=True,
                     icon="HIDE_OFF" if props.show_shadow_volume else "HIDE_ON")
            row = col.row(align=True)
            row.prop(props, "region_points")
            row.prop(props, "region_point_size", text="Size")
        col.separator()
        op = col.operator("fz.render_figure", text="Render Figure", icon="RENDER_STILL")
        if props is not None:
            op.cell_width, op.samples = props.figure_cell_width, props.figure_samples
            op.regions = props.figure_regions
            row = col.row(align=True)
            row.prop(props, "figure_cell_width", text="Width")
            row.prop(props, "figure_samples", text="Samples")
            col.prop(props, "figure_regions")
            col.prop(props, "figure_path", text="")


class FZ_PT_body(_FZPanel, bpy.types.Panel):
    """The fitted body the active object belongs to: what was fitted, how well, export."""

    bl_idname = "FZ_PT_body"
    bl_label = "Selected Body"
    bl_parent_id = "FZ_PT_main"

    @classmethod
    def poll(cls, context):
        from .rig_builder import body_of

        return body_of(getattr(context, "active_object", None)) is not None

    def draw(self, context):
        from .metric_text import FORMATS, value_text
        from .rig_builder import body_metrics, body_of, frame_slot

        layout = self.layout
        body = body_of(context.active_object)
        if body is None:
            layout.label(text="Select a fitted body")
            return
        props = scene_props(context)
        col = layout.column(align=True)
        col.label(text=body.name, icon="OUTLINER_OB_MESH")
        frames = list(body.get("fz_frames", []))
        col.label(text=f"{body.get('fz_method', '?')} on {body.get('fz_recording', '?')}, {len(frames)} frame(s)")
        means = body.get("fz_metrics_mean")
        metrics = body_metrics(body)
        slot = frame_slot(body, context.scene.frame_current)
        box = layout.box()
        grid = box.grid_flow(row_major=True, columns=3, even_columns=True, align=True)
        for cell in ("", "mean", "this frame"):
            grid.label(text=cell)
        for key, (label, *_fmt, arrow) in FORMATS.items():
            grid.label(text=f"{label} {arrow}")
            grid.label(text=value_text(key, means.get(key) if means is not None else None))
            grid.label(text=value_text(key, metrics[key][slot] if slot is not None and key in metrics else None))
        if slot is not None:
            box.label(text=f"frame {frames[slot]}")
            flags = list(body.get("fz_flags", []))
            if slot < len(flags) and flags[slot]:
                # a body outside the human range or off its support is a warning, the other
                # flags are information
                names = flags[slot].split(",")
                warnings = [text for flag, text in WARNING_FLAGS.items() if flag in names]
                box.label(text=f"flags: {flags[slot]}", icon="ERROR" if warnings else "INFO")
                for text in warnings:
                    box.label(text=text)
        else:
            box.label(text="no fit at the current frame")
        col = layout.column(align=True)
        op = col.operator("fz.export_result", text="Export Result", icon="EXPORT")
        if props is not None:
            for attr in ("fbx", "gltf", "abc", "pkl", "npz"):
                setattr(op, f"use_{attr}", getattr(props, f"export_{attr}"))
            row = col.row(align=True)
            for attr in ("fbx", "gltf", "abc", "pkl", "npz"):
                row.prop(props, f"export_{attr}", toggle=True)
            col.prop(props, "export_dir", text="")


class FZ_PT_advanced(_FZPanel, bpy.types.Panel):
    bl_idname = "FZ_PT_advanced"
    bl_label = "Advanced"
    bl_parent_id = "FZ_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        props = scene_props(context)
        if props is None:
            return
        layout.use_property_split = True
        layout.use_property_decorate = False
        col = layout.column()
        col.prop(props, "results_root")
        col.prop(props, "overrides")


CLASSES = (FZ_PT_main, FZ_PT_import, FZ_PT_fit, FZ_PT_analyse, FZ_PT_body, FZ_PT_advanced)
