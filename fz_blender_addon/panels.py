"""The "FZ Fit" tab of the 3D viewport's sidebar (N panel).

``FZ_PT_main`` holds the data settings (data root, recording, frames, method); sub-panels hold the
actions. Later work adds its own sub-panels (Fit, Analyse, Export) with ``bl_parent_id =
"FZ_PT_main"``, each showing only operators that exist.
"""
from __future__ import annotations

import bpy

from .preferences import get_preferences
from .properties import scene_props

CATEGORY = "FZ Fit"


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
            layout.label(text=f"{body}, {prefs.device.upper()}, {prefs.quality}", icon="PREFERENCES")


class FZ_PT_import(_FZPanel, bpy.types.Panel):
    bl_idname = "FZ_PT_import"
    bl_label = "Import"
    bl_parent_id = "FZ_PT_main"

    def draw(self, context):
        layout = self.layout
        props = scene_props(context)
        has_data = props is not None and bool(props.data_root.strip()) and bool(props.recording.strip())
        col = layout.column(align=True)
        row = col.row(align=True)
        row.enabled = has_data
        row.operator("fz.import_scene", text="Import Scene", icon="SCENE_DATA")
        op = col.operator("fz.import_scene", text="Import Scene .ply...", icon="FILEBROWSER")
        op.use_file_browser = True
        row = col.row(align=True)
        row.enabled = has_data
        row.operator("fz.import_frame", text="Import Frame", icon="POINTCLOUD_DATA")


CLASSES = (FZ_PT_main, FZ_PT_import)
