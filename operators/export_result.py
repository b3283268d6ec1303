"""``fz.export_result``: the selected fitted body to FBX, glTF, Alembic, PROX pkl and npz.

Into a folder of its own inside the export folder (operator ``directory`` or the panel's),
named after the body (``<method> <recording>``, ``... frame <n>``, ``... compare <n>``: the
method, the recording and what made it), so two bodies never share a folder. For a body ``B``:

* ``B/B.fbx``: Blender's FBX exporter on the armature + skinned mesh with Blender's default
  bake settings; the body's action goes out as one take (through a temporary NLA strip,
  ``bake_anim_use_all_actions`` off: other bodies' actions drive the same bone names), covering
  frames 1 to the body's last, so that Blender's importer, with its defaults, puts every key
  back on its frame (FBX is Y-up: the exporter converts, importers convert back);
* ``B/B.glb`` (``use_gltf``, off by default): Blender's glTF exporter (binary glTF), the same
  armature, mesh and take, with
  every skinning influence (the body models weigh a vertex by up to 8 bones; glTF's usual 4
  move it by millimetres);
* ``B/B.abc``: Blender's Alembic exporter, the deformed mesh per frame;
* ``B/<method>/<rec>/results/<frame>/000.pkl`` (+ ``meshes/<frame>/000.ply``, ``metrics/<frame>.json``):
  the PROX-compatible results of every fitted frame (``core.data.writer.write_fit``) from the
  parameters stored on the body, meshes by the body model;
* ``B/B.npz``: the parameters per frame (``global_orient``, ``transl``, ``body_pose``,
  ``betas``: (T, n)), ``frames``, ``frame_numbers``, the rig's ``rig_betas`` and the metrics per
  frame (``metric_<name>``);
* ``B/fz_export.json``: which body (its name and build id) the folder holds and the files
  written. Exporting the same body again replaces those files (and only those); a folder
  holding another build of a body of the same name (a re-fit) is replaced only with
  ``overwrite``.

The selection, active object, frame and frame range are restored afterwards.
"""
from __future__ import annotations

import json
import os
import re
from pathlib import Path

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
    bl_options = {"REGISTER", "UNDO"}  # Adjust Last Operation: formats, folder (the scene is not changed)
    MANIFEST = "fz_export.json"

    directory: StringProperty(name="Folder", subtype="DIR_PATH", default="", options={"SKIP_SAVE"},
                              description="Export folder; empty: the panel's export folder")
    use_fbx: BoolProperty(name="FBX", default=True, description="Armature + mesh with the animation (FBX)")
    use_gltf: BoolProperty(name="glTF", default=False,
                           description="Armature + mesh with the animation (binary glTF, .glb). Off by default: after "
                                       "it, the bpy module's Python exit can hang (seen with 4.5 after a fit)")
    use_abc: BoolProperty(name="Alembic", default=True, description="The deformed mesh per frame (Alembic)")
    use_pkl: BoolProperty(name="PROX pkl", default=True, description="PROX-layout results (pkl, ply, json) per frame")
    use_npz: BoolProperty(name="Parameters (.npz)", default=True, description="The fitted parameters per frame")
    overwrite: BoolProperty(name="Overwrite", default=False, options={"SKIP_SAVE"},
                            description="Replace the export of an earlier build of a body of the same name")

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
        parent = os.path.abspath(common.output_path((self.directory or props.export_dir).strip() or "//fz_export/"))
        stem = safe_name(body.name)
        folder = os.path.join(parent, stem)
        method, rec = body.get("fz_method", "fit"), body.get("fz_recording", "recording")
        base = os.path.join(folder, stem)
        numbers = rig_builder.frame_numbers(body)
        if not numbers:
            raise FZError(f"{body.name}: no fitted frames stored on the body")
        self._clear_previous(body, folder)
        os.makedirs(folder, exist_ok=True)
        written = []
        wm = context.window_manager
        steps = sum([self.use_fbx, self.use_gltf, self.use_abc, self.use_pkl, self.use_npz])
        wm.progress_begin(0, max(steps, 1))
        try:
            done = 0
            if self.use_fbx or self.use_gltf or self.use_abc:
                written += self._blender_exports(context, body, rig, base, min(numbers), max(numbers))
                done += self.use_fbx + self.use_gltf + self.use_abc
                wm.progress_update(done)
            if self.use_pkl:
                written += self._pkl(context, body, folder, method, rec)
                done += 1
                wm.progress_update(done)
            if self.use_npz:
                written.append(self._npz(body, base + ".npz"))
        finally:
            wm.progress_end()
            self._write_manifest(body, folder, written)
            _shareable(p for p in Path(folder).rglob("*") if p.is_file())  # the body's own folder
        self.report({"INFO"}, f"Exported {body.name} ({len(numbers)} frame(s)) to {folder}: "
                              + ", ".join(os.path.relpath(p, folder) for p in written[:6])
                              + (" ..." if len(written) > 6 else ""))
        return {"FINISHED"}

    def _clear_previous(self, body, folder) -> None:
        """Remove what an earlier export of this body wrote into ``folder`` (the files its
        manifest lists); refuse, unless ``overwrite``, when the manifest names another build."""
        from ..core.errors import FZError

        path = os.path.join(folder, self.MANIFEST)
        if not os.path.isfile(path):
            return
        try:
            with open(path, encoding="utf-8") as f:
                manifest = json.load(f)
        except (OSError, ValueError) as e:
            raise FZError(f"{path}: unreadable export manifest ({e}); export elsewhere or remove the folder") from None
        if manifest.get("uid") != body.get("fz_uid") and not self.overwrite:
            raise FZError(f"{folder} holds the export of an earlier fit of {manifest.get('body', '?')} "
                          f"(exported {manifest.get('time', '?')}): tick Overwrite to replace it, or export elsewhere")
        for rel in manifest.get("files", []):
            p = os.path.normpath(os.path.join(folder, rel))
            if os.path.commonpath([p, os.path.normpath(folder)]) == os.path.normpath(folder) and os.path.isfile(p):
                os.remove(p)

    def _write_manifest(self, body, folder, written) -> None:
        import time

        from ..core.data import atomic_write_bytes

        manifest = {"body": body.name, "uid": body.get("fz_uid", ""), "method": body.get("fz_method", ""),
                    "recording": body.get("fz_recording", ""), "frames": list(body.get("fz_frames", [])),
                    "time": time.strftime("%Y-%m-%d %H:%M:%S"),
                    "files": sorted(os.path.relpath(p, folder) for p in written)}
        atomic_write_bytes(Path(os.path.join(folder, self.MANIFEST)), json.dumps(manifest, indent=1).encode())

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
            track = restore = None
            if self.use_fbx or self.use_gltf:
                track, restore = _take_strip(rig, body.name)
            try:
                if self.use_fbx:
                    path = base + ".fbx"
                    res = bpy.ops.export_scene.fbx(
                        filepath=path, check_existing=False, use_selection=True,
                        object_types={"ARMATURE", "MESH"}, add_leaf_bones=False, bake_anim_use_all_actions=False)
                    if "FINISHED" not in res or not os.path.isfile(path):
                        raise RuntimeError(f"{path}: the FBX exporter wrote nothing")
                    out.append(path)
                if self.use_gltf:
                    path = base + ".glb"
                    res = bpy.ops.export_scene.gltf(filepath=path, check_existing=False, export_format="GLB",
                                                    use_selection=True, export_animation_mode="NLA_TRACKS",
                                                    export_all_influences=True)
                    if "FINISHED" not in res or not os.path.isfile(path):
                        raise RuntimeError(f"{path}: the glTF exporter wrote nothing")
                    out.append(path)
            finally:
                if track is not None:
                    rig.animation_data.nla_tracks.remove(track)
                    restore()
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
        """PROX-layout results under ``folder/<method>/`` (``tasks.write_prox_results``)."""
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


def _shareable(paths) -> None:
    """The usual permissions (0666 less the umask, as Blender's own exporters leave them) on
    files the engine wrote through its private temporary files (0600)."""
    umask = os.umask(0)
    os.umask(umask)
    for p in paths:
        try:
            os.chmod(p, 0o666 & ~umask)
        except OSError:
            pass


def _take_strip(rig, name: str):
    """A temporary NLA track holding the rig's action as one strip over frames 1 to its last key
    (keys before the first fitted frame hold its pose): the exporters write a strip as a take
    starting at its first frame and Blender's importers put that at frame 1, so every key comes
    back on its own frame. Returns ``(track, restore)``: the caller removes the track and calls
    ``restore()`` (the action's own frame range)."""
    action = rig.animation_data.action
    saved = (action.use_frame_range, action.frame_start, action.frame_end)
    last = float(action.frame_range[1])
    action.use_frame_range = True
    action.frame_start, action.frame_end = 1.0, max(last, 1.0)
    track = rig.animation_data.nla_tracks.new()
    track.name = name[:63]
    track.strips.new(name[:63], 1, action)

    def restore():
        action.use_frame_range = saved[0]
        if saved[0]:
            action.frame_start, action.frame_end = saved[1], saved[2]
    return track, restore


CLASSES = (FZ_OT_export_result,)
