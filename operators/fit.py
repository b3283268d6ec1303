"""``fz.fit_body``, ``fz.fit_sequence``, ``fz.compare_methods``: fitted bodies, rigged and animated.

The engine (``core.fit.batch.fit_recording``) runs in a worker thread (``job_operator``); the
result is built on the main thread, in one ``convert.Builder`` (nothing is left on failure):

* a collection ``FZ <method> <recording>`` holding the body ``<method> <recording>`` (a mesh
  skinned to an armature ``<method> <recording> rig``, keyed at Blender frame ``index + 1``
  of every fitted frame; ``rig_builder``), its metrics as custom properties;
* for a sequence, the scene's frame range set to the fitted frames (30 fps);
* ``fz.compare_methods``: the current frame fitted by ours, PROX-D and SMPLify-D, each body in
  its method's colour, overlaid (or side by side: the panel's offset, along the camera's x
  axis), in a collection ``FZ compare <recording> frame <n>`` (n: the Blender frame).

The method comes from the scene settings; the body model, the quality preset and the optional
external engine (a Python interpreter the fit then runs in, as a child process) from the
preferences; the scene's "config overrides" (advanced) are applied to every method. With a
results root set, every fit is also written in PROX's layout under ``<root>/<method>``.
"""
from __future__ import annotations

import os

import bpy
import numpy as np
from bpy.props import BoolProperty, StringProperty

from ..fz_blender_addon import common, convert, rig_builder
from ..fz_blender_addon.preferences import body_model_request, external_python, get_preferences
from ..fz_blender_addon.properties import scene_props
from .job_operator import JobOperator


def fit_request(context, names=None, frames=None, methods=None, output: str = "", resume=False, overwrite=None):
    """A ``tasks.FitRequest`` from the scene settings and the preferences (main thread)."""
    from ..fz_blender_addon import tasks

    props = scene_props(context)
    prefs = get_preferences(context)
    model, kwargs = body_model_request(prefs)
    method = props.method
    root = common.abspath(props.results_root.strip()) if props.results_root.strip() else None
    methods = tuple(methods or (method,))
    out_dirs = None
    if output:  # one method: that folder; several: a folder per method inside it
        folder = os.path.abspath(common.abspath(output))
        out_dirs = {m: folder if len(methods) == 1 else os.path.join(folder, m) for m in methods}
    return tasks.FitRequest(
        data_root=os.path.abspath(common.abspath(props.data_root.strip())) if props.data_root.strip() else "",
        recording=props.recording.strip(), frames=frames, names=names, methods=methods,
        overrides=tuple(tasks.parse_overrides(props.overrides)), quality=prefs.quality if prefs else "balanced",
        body_model=model, body_model_kwargs=kwargs, out_root=os.path.abspath(root) if root else None,
        out_dirs=out_dirs, resume=bool(resume), overwrite=(not resume) if overwrite is None else bool(overwrite),
        external_python=external_python(prefs))


def summary(body) -> str:
    """``NC 97.1 % ↑, VNC ..., PM 41.0 mm ↓, 3.2 s/frame``: the body's mean metrics."""
    from ..fz_blender_addon.metric_text import metric_text, value_text

    m = body.get("fz_metrics_mean")
    if m is None:
        return ""
    return ", ".join(metric_text(k, m.get(k)) for k in ("nc", "vnc", "pm")) + f", {value_text('time_s', m.get('time_s'))}/frame"


def build_fits(operator, context, batch, collection_name: str, offset: float = 0.0, frame_range: bool = True,
               role: str = rig_builder.SEQUENCE_ROLE):
    """Bodies of every method of a ``tasks.FitBatch`` into the collection ``collection_name``
    (reused when it exists); returns the bodies. The body a previous run of the same operator
    made for a method and recording (``rig_builder.find_result``) is replaced: the new one takes
    its name, the old one is removed once the new one is built (kept when the build fails)."""
    scene = context.scene
    made = []
    direction = None
    if offset:
        from ..fz_blender_addon import tasks

        c2w, _ = tasks.camera_of(batch.data_root, batch.recording)
        x = np.array([c2w[0, 0], c2w[1, 0], 0.0])  # the camera's x axis, horizontal (z up)
        direction = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-6 else np.array([1.0, 0.0, 0.0])
    fitted = [(m, mf) for m, mf in batch.methods.items() if mf.fits]
    number = min(rig_builder.blender_frame(f.index) for _, mf in fitted for f in mf.fits) if fitted else 0
    old = [rig_builder.find_result(scene, role, m, batch.recording, number) for m, _ in fitted]
    replacing = rig_builder.Replacing(old)
    try:
        with convert.Builder(scene) as b:
            coll = convert.find_collection(scene, collection_name)
            new_coll = coll is None
            if new_coll:
                coll = convert.new_collection(b, collection_name)
                coll["fz_recording"] = batch.recording
            numbers = []
            for method, mf in fitted:
                mat = rig_builder.method_material(b, method)
                shift = direction * offset * len(made) if direction is not None else None
                name = rig_builder.body_name(method, batch.recording, role, number)
                rig, body = rig_builder.build_body(b, context, mf.rig, mf.fits, method, batch.recording,
                                                   batch.scene_name, batch.data_root, batch.model_name, name=name,
                                                   material=mat, offset=shift)
                for o in (rig, body):
                    o["fz_role"] = role
                    o["fz_role_frame"] = number
                if mf.out:
                    body["fz_results"] = mf.out
                b.link_object(rig, coll)
                b.link_object(body, coll)
                made.append((rig, body))
                numbers += [rig_builder.blender_frame(f.index) for f in mf.fits]
            if new_coll:
                b.link_collection(coll)
            if frame_range:
                rig_builder.set_frame_range(b, scene, numbers)
    except BaseException:
        replacing.restore()
        raise
    replaced = [n for n, x in zip(replacing.names, replacing.blocks) if x.get(convert.TAG) == rig_builder.BODY_KIND]
    replacing.done()
    if replaced:
        operator.report({"INFO"}, "replaced the earlier result " + ", ".join(replaced))
    if numbers:
        scene.frame_set(min(numbers))
    rig_builder.select_only(context, [o for pair in made for o in pair], active=made[0][1] if made else None)
    for method, mf in batch.methods.items():
        for name, msg in mf.failed:
            operator.report({"WARNING"}, f"{method}: skipped {msg}")
    return [body for _, body in made]


class _FitOperator(JobOperator):
    resume: BoolProperty(default=False, options={"HIDDEN", "SKIP_SAVE"},
                         description="Skip frames already in the output folder (batch)")
    overwrite: BoolProperty(default=False, options={"HIDDEN", "SKIP_SAVE"},
                            description="Replace results already in the output folder (batch)")
    output: StringProperty(default="", subtype="DIR_PATH", options={"HIDDEN", "SKIP_SAVE"},
                           description="This method's output folder (PROX layout); empty: the results root, if set")
    warm_start: BoolProperty(default=True, options={"HIDDEN", "SKIP_SAVE"},
                             description="Start each frame from the previous frame's fit")

    def _fit_work(self, context, names=None, frames=None, methods=None):
        from ..fz_blender_addon import tasks

        req = fit_request(context, names=names, frames=frames, methods=methods, output=self.output,
                          resume=self.resume, overwrite=True if self.overwrite else None)
        req.warm_start = bool(self.warm_start)
        return tasks.fit_work(req)

    def _finish_one_method(self, context, batch, what: str, cancelled: str, frame_range: bool, role: str):
        """Fit Body / Fit Sequence: the method's body into ``FZ <method> <recording>``."""
        if batch.fitted == 0:
            self.report({"WARNING"}, f"{what}: {cancelled}")
            return {"CANCELLED"}
        method = next(iter(batch.methods))
        bodies = build_fits(self, context, batch, f"FZ {method} {batch.recording}", frame_range=frame_range,
                            role=role)
        self._report_done(batch, bodies, what)
        return {"FINISHED"}

    def _report_done(self, batch, bodies, what: str):
        if batch.cancelled:
            self.report({"WARNING"}, f"{what}: cancelled; kept the {batch.fitted} frame(s) fitted before")
        for body in bodies:
            n = len(body.get("fz_frames", []))
            self.report({"INFO"}, f"{body.name}: {n} frame(s), {summary(body)}")


class FZ_OT_fit_body(_FitOperator, bpy.types.Operator):
    """Fit a body to the current frame of the recording with the scene's method (Esc cancels)"""

    bl_idname = "fz.fit_body"
    bl_label = "Fit Body"
    bl_options = {"REGISTER", "UNDO"}

    frame: StringProperty(name="Frame", default="", options={"SKIP_SAVE"},
                          description="Frame to fit (a name or an index); empty: the one at the current frame")

    def make_job(self, context):
        props, _ds, rec, name = common.frame_target(context, self.frame)
        self._frame_name = name
        return f"Fit {props.method} {rec} {name}", self._fit_work(context, names=[name])

    def finish(self, context, batch):
        return self._finish_one_method(context, batch, "Fit Body", "cancelled", frame_range=False,
                                       role=rig_builder.FRAME_ROLE)


class FZ_OT_fit_sequence(_FitOperator, bpy.types.Operator):
    """Fit bodies to the selected frames of the recording (animated armature); Esc cancels, keeping the frames fitted so far"""

    bl_idname = "fz.fit_sequence"
    bl_label = "Fit Sequence"
    bl_options = {"REGISTER", "UNDO"}

    frames: StringProperty(name="Frames", default="", options={"SKIP_SAVE"},
                           description="Frames to fit (0, start:stop:step or names); empty: the scene's FZ Fit setting")

    def make_job(self, context):
        props = scene_props(context)
        ds = common.open_dataset(props.data_root)
        rec = common.require_recording(props)
        names = ds.select(rec, self.frames.strip() or props.frames)
        return f"Fit {props.method} {rec} ({len(names)} frames)", self._fit_work(context, names=names)

    def finish(self, context, batch):
        return self._finish_one_method(context, batch, "Fit Sequence", "cancelled before the first frame was fitted",
                                       frame_range=True, role=rig_builder.SEQUENCE_ROLE)


class FZ_OT_compare_methods(_FitOperator, bpy.types.Operator):
    """Fit the current frame with ours, PROX-D and SMPLify-D and overlay the three bodies (or side by side)"""

    bl_idname = "fz.compare_methods"
    bl_label = "Compare Methods"
    bl_options = {"REGISTER", "UNDO"}

    frame: StringProperty(name="Frame", default="", options={"SKIP_SAVE"},
                          description="Frame to fit (a name or an index); empty: the one at the current frame")

    def make_job(self, context):
        from ..core.fit.config import COMPARED

        _props, _ds, rec, name = common.frame_target(context, self.frame)
        self._frame_name = name
        return f"Compare methods on {rec} {name}", self._fit_work(context, names=[name], methods=COMPARED)

    def finish(self, context, batch):
        if batch.fitted == 0:
            self.report({"WARNING"}, "Compare Methods: cancelled")
            return {"CANCELLED"}
        props = scene_props(context)
        number = rig_builder.blender_frame(next(f.index for mf in batch.methods.values() for f in mf.fits))
        bodies = build_fits(self, context, batch, f"FZ compare {batch.recording} frame {number}",
                            offset=float(props.compare_offset), frame_range=False, role=rig_builder.COMPARE_ROLE)
        missing = [m for m, mf in batch.methods.items() if not mf.fits]
        if missing:
            self.report({"WARNING"}, f"Compare Methods: no fit for {', '.join(missing)}")
        self._report_done(batch, bodies, "Compare Methods")
        return {"FINISHED"}


CLASSES = (FZ_OT_fit_body, FZ_OT_fit_sequence, FZ_OT_compare_methods)
