"""``fz.import_capture``: your own RGB-D capture (a folder with ``color/``, ``depth/`` and
``intrinsics.json``, a Record3D ``.r3d`` file or a RealSense ``.bag`` / ``.db3`` recording)
turned into a PROX-layout dataset by ``fz capture import`` (keypoints and person mask by the
built-in detector, the room from the capture), then its room and camera imported
(``fz.import_scene``), the detected keypoints drawn on the frames behind the camera view,
ready for Fit Body / Fit Sequence.

The import runs in a worker thread (``job_operator``): progress per frame in the status bar, Esc
cancels between frames and leaves nothing on disk (the dataset is built in a hidden folder and
moved into place at the end). The scene settings then point at the new dataset and recording.
"""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty

from ..fz_blender_addon import common
from ..fz_blender_addon.properties import scene_props
from .job_operator import JobOperator

SCENE_MODES = [
    ("capture", "From the capture", "The room from the capture's own depth (where the person is not)"),
    ("mesh", "Mesh file", "Your room mesh (.ply / .obj, metres, z up), aligned to the first frame by ICP"),
    ("none", "None", "No room: only a floor, so fit with SMPLify-D"),
]


class FZ_OT_import_capture(JobOperator, bpy.types.Operator):
    """Import your own RGB-D capture (a folder with color/, depth/, intrinsics.json, or a .r3d / .bag / .db3 file): keypoints, person mask and room found for you (Esc cancels)"""

    bl_idname = "fz.import_capture"
    bl_label = "Import Capture"
    bl_options = {"REGISTER"}

    directory: StringProperty(name="Capture folder", subtype="DIR_PATH", default="", options={"SKIP_SAVE"},
                              description="The folder holding color/, depth/ and intrinsics.json")
    filepath: StringProperty(name="Capture file", subtype="FILE_PATH", default="", options={"SKIP_SAVE"},
                             description="Instead of a folder: a Record3D .r3d file or a RealSense .bag / .db3 "
                                         "recording")
    filter_glob: StringProperty(default="*.r3d;*.bag;*.db3", options={"HIDDEN", "SKIP_SAVE"})
    output: StringProperty(name="Dataset folder", subtype="DIR_PATH", default="", options={"SKIP_SAVE"},
                           description="Where the PROX-layout dataset is written (must be new or empty); "
                                       "empty: <capture folder>_fz beside it")
    scene_mode: EnumProperty(name="Room", items=SCENE_MODES, default="capture")
    scene_mesh: StringProperty(name="Room mesh", subtype="FILE_PATH", default="", options={"SKIP_SAVE"},
                               description="For Room = Mesh file: the room mesh (.ply / .obj)")
    overwrite: BoolProperty(name="Replace", default=False, options={"SKIP_SAVE"},
                            description="Replace a dataset folder that is not empty")
    import_room: BoolProperty(name="Import the room and camera", default=True, options={"SKIP_SAVE"})
    show_keypoints: BoolProperty(name="Keypoints behind the camera view", default=True, options={"SKIP_SAVE"},
                                 description="Show the detected keypoints drawn on each frame behind the camera's "
                                             "view (an image sequence that follows the timeline)")

    def invoke(self, context, event):
        if not self.directory and not self.filepath:  # from the panel: choose the folder first, then run modal
            self._browsed = True
            context.window_manager.fileselect_add(self)
            return {"RUNNING_MODAL"}
        return super().invoke(context, event)

    def execute(self, context):
        # after the file browser Blender calls execute: run modal there too, unless headless
        if getattr(self, "_browsed", False) and not bpy.app.background and context.window is not None:
            self._browsed = False
            return self._launch(context, modal=True)
        return super().execute(context)

    def make_job(self, context):
        from ..fz_blender_addon import capture_tasks

        source = capture_tasks.pick_source(common.abspath(self.directory.strip()) if self.directory.strip() else "",
                                           common.abspath(self.filepath.strip()) if self.filepath.strip() else "")
        req = capture_tasks.CaptureRequest(source=source,
                                           out=common.abspath(self.output.strip()) if self.output.strip() else "",
                                           scene_mode=self.scene_mode,
                                           scene_mesh=common.abspath(self.scene_mesh.strip()) if self.scene_mesh.strip() else "",
                                           overwrite=self.overwrite)
        return "Import Capture", capture_tasks.capture_import_work(req)

    def finish(self, context, report):
        props = scene_props(context)
        props.data_root = str(report.out)
        props.recording = report.recording
        for note in report.notes:
            self.report({"WARNING"} if report.failed else {"INFO"}, note)
        self.report({"INFO"}, f"Import Capture: {len(report.frames)} frame(s) into {report.out} as {report.recording}")
        if self.import_room:
            try:
                bpy.ops.fz.import_scene()
            except RuntimeError as e:
                self.report({"WARNING"}, f"Import Capture: the dataset is written, but its room could not be imported: {e}")
            else:
                if self.show_keypoints:
                    self._show_keypoints(context, report)
        return {"FINISHED"}

    def _show_keypoints(self, context, report) -> None:
        """The keypoint pictures (``core.capture.keypoint_preview``) as the capture camera's
        background sequence, in place of the plain colour image (hidden, not removed)."""
        from ..core.capture.keypoint_preview import PREVIEW_DIR, preview_name
        from ..fz_blender_addon import convert
        from .import_scene import existing_camera

        first = report.out / PREVIEW_DIR / report.recording / preview_name(0)
        cam = existing_camera(context.scene, report.scene)
        if cam is None or not first.is_file():
            self.report({"WARNING"}, f"Import Capture: no camera or no keypoint pictures ({first}) to show")
            return
        with convert.Builder(context.scene) as b:
            for bg in cam.data.background_images:
                b.set_later(bg, "show_background_image", False)
            if convert.camera_background(b, cam, str(first), flip_x=False, frames=len(report.frames)) is None:
                raise RuntimeError(f"{first}: cannot read the keypoint picture")


CLASSES = (FZ_OT_import_capture,)
