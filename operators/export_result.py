"""``fz.export_result``: the selected fitted body to FBX, Alembic, PROX pkl and npz.

Into the export folder (operator ``directory`` or the panel's), for a body ``<method> <rec>``:

* ``<method>_<rec>.fbx``: Blender's FBX exporter on the armature + skinned mesh, the animation
  baked over the body's fitted frames (FBX is Y-up: the exporter converts, importers convert
  back);
* ``<method>_<rec>.abc``: Blender's Alembic exporter, the deformed mesh per frame;
* ``<method>/<rec>/results/<frame>/000.pkl`` (+ ``meshes/<frame>/000.ply``, ``metrics/<frame>.json``):
  the PROX-compatible results of every fitted frame (``core.data.writer.write_fit``) from the
  parameters stored on the body, meshes by the body model;
* ``<method>_<rec>.npz``: the parameters per frame (``global_orient``, ``transl``,
  ``body_pose``, ``betas``: (T, n)), ``frames``, ``frame_numbers``, the rig's ``rig_betas`` and the
  metrics per frame (``metric_<name>``).

The selection, active object, frame and frame range are restored afterwards.
"""
from __future__ import annotations

import os
import re

import bpy
import numpy as np
from bpy.props import BoolProperty, StringProperty

from ..fz_blender_addon import common, rig_builder
from ..fz_blender_addon.preferences import body_model_request, get_preferences
from ..fz_blender_addon.properties import scene_props


def safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "body"


class FZ_OT_export_result(bpy.types.Operator):
    """Export the selected fitted body: FBX and Alembic (Blender's exporters), PROX pkl results and an npz of the parameters"""

    bl_idname = "fz.export_result"
    bl_label = "Export Result"
    bl_options = {"REGISTER"}

    directory: StringProperty(name="Folder", subtype="DIR_PATH", default="", options={"SKIP_SAVE"},
                              description="Export folder; empty: the panel's export folder")
    use_fbx: BoolProperty(name="FBX", default=True, description="Armature + mesh with the animation (FBX)")
    use_abc: BoolProperty(name="Alembic", default=True, description="The deformed mesh per frame (Alembic)")
    use_pkl: BoolProperty(name="PROX pkl", default=True, description="PROX-layout results (pkl, ply, json) per frame")
    use_npz: BoolProperty(name="Parameters (.npz)", default=True, description="The fitted parameters per frame")

    @classmethod
    def poll(cls, context):
        return common.object_mode_poll(context) and rig_builder.body_of(context.active_object) is not None

    def execute(self, context):
        return common.run_reporting(self, lambda: self._run(context))

    def _run(self, context):
        from ..core.errors import FZError

        body = rig_builder.body_of(context.active_object)
        if body is None:
            raise FZError("select a fitted body (or its rig) to export")
        rig = rig_builder.rig_of(body)
        if rig is None:
            raise FZError(f"{body.name}: its armature is missing (the body was unparented or the rig deleted)")
        props = scene_props(context)
        folder = os.path.abspath(common.abspath((self.directory or props.export_dir).strip() or "//fz_export/"))
        os.makedirs(folder, exist_ok=True)
        method, rec = body.get("fz_method", "fit"), body.get("fz_recording", "recording")
        base = os.path.join(folder, safe_name(f"{method}_{rec}"))
        numbers = rig_builder.frame_numbers(body)
        if not numbers:
            raise FZError(f"{body.name}: no fitted frames stored on the body")
        written = []
        wm = context.window_manager
        steps = sum([self.use_fbx, self.use_abc, self.use_pkl, self.use_npz])
        wm.progress_begin(0, max(steps, 1))
        try:
            done = 0
            if self.use_fbx or self.use_abc:
                written += self._blender_exports(context, body, rig, base, min(numbers), max(numbers))
                done += self.use_fbx + self.use_abc
                wm.progress_update(done)
            if self.use_pkl:
                written += self._pkl(context, body, folder, method, rec)
                done += 1
                wm.progress_update(done)
            if self.use_npz:
                written.append(self._npz(body, base + ".npz"))
        finally:
            wm.progress_end()
        self.report({"INFO"}, f"Exported {body.name} ({len(numbers)} frame(s)) to {folder}: "
                              + ", ".join(os.path.relpath(p, folder) for p in written[:6])
                              + (" ..." if len(written) > 6 else ""))
        return {"FINISHED"}

    def _blender_exports(self, context, body, rig, base, start, end) -> list[str]:
        scene = context.scene
        view_layer = context.view_layer
        saved = (scene.frame_start, scene.frame_end, scene.frame_current)
        prev_sel = [o for o in view_layer.objects if o.select_get()]
        prev_active = view_layer.objects.active
        out = []
        try:
            rig_builder.select_only(context, [rig, body], active=rig)
            scene.frame_start, scene.frame_end = int(start), int(end)
            if self.use_fbx:
                path = base + ".fbx"
                res = bpy.ops.export_scene.fbx(
                    filepath=path, check_existing=False, use_selection=True, object_types={"ARMATURE", "MESH"},
                    add_leaf_bones=False, use_armature_deform_only=False, bake_anim=True,
                    bake_anim_use_all_bones=True, bake_anim_use_nla_strips=False, bake_anim_use_all_actions=False,
                    bake_anim_force_startend_keying=True, bake_anim_step=1.0, bake_anim_simplify_factor=0.0,
                    use_mesh_modifiers=False, mesh_smooth_type="FACE", axis_forward="-Z", axis_up="Y")
                if "FINISHED" not in res or not os.path.isfile(path):
                    raise RuntimeError(f"{path}: the FBX exporter wrote nothing")
                out.append(path)
            if self.use_abc:
                path = base + ".abc"
                res = bpy.ops.wm.alembic_export(
                    filepath=path, check_existing=False, start=int(start), end=int(end), selected=True,
                    visible_objects_only=False, flatten=False, uvs=True, normals=True, export_custom_properties=True,
                    as_background_job=False, evaluation_mode="VIEWPORT", init_scene_frame_range=False)
                if "FINISHED" not in res or not os.path.isfile(path):
                    raise RuntimeError(f"{path}: the Alembic exporter wrote nothing")
                out.append(path)
        finally:
            scene.frame_start, scene.frame_end = saved[0], saved[1]
            scene.frame_set(saved[2])
            rig_builder.select_only(context, [o for o in prev_sel if rig_builder._alive(o)], active=None)
            if prev_active is not None and rig_builder._alive(prev_active) and prev_active.name in view_layer.objects:
                view_layer.objects.active = prev_active
        return out

    def _pkl(self, context, body, folder, method, rec) -> list[str]:
        from ..fz_blender_addon import tasks

        params = rig_builder.body_params(body)
        metrics = rig_builder.body_metrics(body)
        names = list(body.get("fz_frames", []))
        flags = list(body.get("fz_flags", [""] * len(names)))
        frames = []
        for t, name in enumerate(names):
            m = {k: float(v[t]) for k, v in metrics.items() if k != "time_s"}
            secs = float(metrics["time_s"][t]) if "time_s" in metrics else 0.0
            frames.append((name, {k: v[t:t + 1] for k, v in params.items()}, m, secs,
                           [f for f in str(flags[t]).split(",") if f] if t < len(flags) else []))
        model, kwargs = body_model_request(get_preferences(context))
        stored = body.get("fz_body_model")
        if stored and stored != model:
            model, kwargs = stored, ({} if stored == "anny" else kwargs)
        paths = tasks.write_prox_results(os.path.join(folder, safe_name(method)), rec, method, frames, model, kwargs)
        return [str(p) for p in paths]

    def _npz(self, body, path) -> str:
        from ..fz_blender_addon import tasks

        payload = {k: v for k, v in rig_builder.body_params(body).items()}
        payload["frames"] = np.asarray(list(body.get("fz_frames", [])), dtype=str)
        payload["frame_numbers"] = np.asarray(rig_builder.frame_numbers(body), np.int64)
        payload["rig_betas"] = np.asarray(body.get("fz_rig_betas", []), np.float32)
        for k, v in rig_builder.body_metrics(body).items():
            payload[f"metric_{k}"] = v
        payload["method"] = np.asarray(str(body.get("fz_method", "")))
        payload["recording"] = np.asarray(str(body.get("fz_recording", "")))
        payload["body_model"] = np.asarray(str(body.get("fz_body_model", "")))
        return str(tasks.write_params_npz(path, payload))


CLASSES = (FZ_OT_export_result,)
