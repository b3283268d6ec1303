"""``fz.import_scene``: a PROX scene (room mesh, world frame) and the Kinect colour camera.

From the scene settings (data root + recording): ``scenes/<scene>.ply``, ``cam2world/<scene>.json``,
``calibration/Color.json`` and, as the camera's background, the colour image of the first selected
frame. Or from a scene ``.ply`` (``filepath``) with its cam2world json (``cam2world_path``; found
next to it in PROX's layout when left empty).

Builds a collection ``FZ <scene>`` holding the room mesh (world frame) and a camera placed by
cam2world with the colour camera's intrinsics, so that looking through it lines up with the
colour image; the scene renders at the colour image's size and uses that camera.

Run again on a scene already imported, it reuses the room and camera there (a missing one is
rebuilt) and leaves the scene's camera and render settings alone.
"""
from __future__ import annotations

from pathlib import Path

import bpy
from bpy.props import BoolProperty, StringProperty

from ..fz_blender_addon import common, convert
from ..fz_blender_addon.properties import scene_props

SCENE_MATERIAL = "FZ scene"
SCENE_COLOR = (0.72, 0.72, 0.70)


def existing_room(scene, scene_name: str):
    """The room mesh of ``scene_name`` an earlier Import Scene put into ``scene``, or None."""
    return next((o for o in scene.objects if o.get(convert.TAG) == "scene" and o.get("fz_scene") == scene_name), None)


def existing_camera(scene, scene_name: str):
    """The colour camera of ``scene_name`` an earlier Import Scene put into ``scene``, or None."""
    return next((o for o in scene.objects if o.get(convert.TAG) == "camera" and o.get("fz_scene") == scene_name),
                None)


class FZ_OT_import_scene(bpy.types.Operator):
    """Import the PROX scene of the recording (room mesh, world frame) and its colour camera"""

    bl_idname = "fz.import_scene"
    bl_label = "Import Scene"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(
        name="Scene .ply", subtype="FILE_PATH", default="", options={"SKIP_SAVE"},
        description="A scene mesh (.ply, world frame) to import instead of the dataset's")
    filter_glob: StringProperty(default="*.ply", options={"HIDDEN"})
    cam2world_path: StringProperty(
        name="cam2world", subtype="FILE_PATH", default="", options={"SKIP_SAVE"},
        description="The scene's cam2world json (4x4, colour camera -> world); "
                    "empty: ../cam2world/<scene>.json next to the .ply")
    use_file_browser: BoolProperty(default=False, options={"HIDDEN", "SKIP_SAVE"})

    @classmethod
    def poll(cls, context):
        return common.object_mode_poll(context)

    def invoke(self, context, event):
        if self.use_file_browser and not self.filepath:
            context.window_manager.fileselect_add(self)
            return {"RUNNING_MODAL"}
        return self.execute(context)

    def execute(self, context):
        return common.run_reporting(self, lambda: self._run(context))

    # -- loading (engine) ------------------------------------------------------------------
    def _from_dataset(self, props, warnings):
        from ..core.errors import FZError

        ds = common.open_dataset(props.data_root)
        rec = common.require_recording(props)
        ds.recording_dir(rec)
        scene = ds.load_scene(ds.scene_name(rec))
        calib = ds.calibration()
        color_path = None
        try:
            frame = ds.select(rec, props.frames)[0]
            color_path = ds.color_path(rec, frame)
            if not color_path.is_file():
                warnings.append(f"{color_path}: colour image not found, the camera has no background")
                color_path = None
        except FZError as e:  # a bad frame selection only costs the background image
            warnings.append(f"no background image ({e})")
        return scene, calib.color_intrinsics, color_path, rec

    def _from_file(self, props, warnings):
        from ..core.data.calibration import load_calibration
        from ..core.data.prox import load_scene_file

        ply = Path(common.abspath(self.filepath))
        if self.cam2world_path:
            c2w = Path(common.abspath(self.cam2world_path))
        else:
            guesses = [ply.parent.parent / "cam2world" / f"{ply.stem}.json", ply.with_suffix(".json")]
            c2w = next((g for g in guesses if g.is_file()), None)
            if c2w is None:
                warnings.append(f"no cam2world json found for {ply.name} (looked for "
                                + ", ".join(str(g) for g in guesses) + "): no camera")
        scene = load_scene_file(ply, c2w)
        intrinsics = None
        if scene.cam2world is not None:
            calib_dir = ply.parent.parent / "calibration"
            if (calib_dir / "Color.json").is_file():
                intrinsics = load_calibration(calib_dir).color_intrinsics
            else:
                ds = common.open_dataset_quiet(props.data_root)
                if ds is not None:
                    intrinsics = ds.calibration().color_intrinsics
                else:
                    warnings.append(f"no calibration found ({calib_dir} or the data root): no camera")
        return scene, intrinsics, None, ""

    # -- building (Blender) ----------------------------------------------------------------
    def _run(self, context):
        props = scene_props(context)
        warnings: list[str] = []
        if self.filepath:
            scene, intr, color_path, rec = self._from_file(props, warnings)
        else:
            scene, intr, color_path, rec = self._from_dataset(props, warnings)

        room, cam = existing_room(context.scene, scene.name), existing_camera(context.scene, scene.name)
        if room is not None and (cam is not None or scene.cam2world is None or intr is None):
            for w in warnings:
                self.report({"WARNING"}, w)
            self.report({"INFO"}, f"Scene {scene.name} is already imported ({room.name}"
                                  + (f", {cam.name}" if cam else "") + "): reused, nothing changed")
            return {"FINISHED"}
        reused = [o.name for o in (room, cam) if o is not None]
        with convert.Builder(context.scene) as b:
            coll = convert.find_collection(context.scene, f"FZ {scene.name}")
            new_coll = coll is None
            if new_coll:
                coll = convert.new_collection(b, f"FZ {scene.name}")
                coll["fz_scene"] = scene.name
            if room is None:
                mat = convert.material(b, SCENE_MATERIAL, SCENE_COLOR)
                room = convert.mesh_object(b, scene.name, scene.vertices, scene.faces, mat, kind="scene")
                room["fz_scene"] = scene.name
                room["fz_source"] = str(scene.path)
                b.link_object(room, coll)
            if cam is None and scene.cam2world is not None and intr is not None:
                cam = convert.camera_object(b, f"{scene.name} camera", scene.cam2world, intr.fx, intr.fy,
                                            intr.cx, intr.cy, intr.width, intr.height)
                cam["fz_scene"] = scene.name
                cam["fz_recording"] = rec
                b.link_object(cam, coll)
                if color_path is not None:
                    img = convert.camera_background(b, cam, str(color_path), flip_x=True)
                    if img is None:
                        warnings.append(f"{color_path}: cannot read the colour image, the camera has no background")
                convert.match_render_to_camera(b, context.scene, cam, intr.fx, intr.fy, intr.width, intr.height)
            if new_coll:
                b.link_collection(coll)

        if reused:
            self.report({"INFO"}, f"reused {', '.join(reused)} (already imported)")
        for w in warnings:
            self.report({"WARNING"}, w)
        what = f"{len(scene.vertices)} vertices, {len(scene.faces)} faces"
        self.report({"INFO"}, f"Imported scene {scene.name} ({what})" + (" with its camera" if cam else ""))
        return {"FINISHED"}
