"""``fz.compute_regions``: the free zone and the truncated shadow volume of the current frame.

Centred on the selected fitted body (its root joint at the current frame, when the body has a
fit there, and its vertices for the free zone's reach), else on the scan's centroid. The free
zone comes from the provider the method's config names (``core.freezone.from_config.make_provider``:
geometric, or the learned FZNet when configured), the shadow volume from
``core.fit.shadow_volume.truncated_shadow_volume``; both run in a worker thread.

Builds two point objects, world frame, in the collection ``FZ regions <recording>``:
``<recording> <frame> free zone`` (material ``FZ free zone``) and ``<recording> <frame> TSV``
(the truncated shadow volume, material ``FZ shadow volume``), replacing earlier ones of the same
frame. The panel's
checkboxes show or hide each kind.
"""
from __future__ import annotations

import bpy
from bpy.props import StringProperty

from ..fz_blender_addon import common, convert, rig_builder
from ..fz_blender_addon.preferences import body_model_request, get_preferences
from ..fz_blender_addon.properties import apply_region_visibility, scene_props
from .job_operator import JobOperator

FREE_ZONE_MATERIAL, FREE_ZONE_COLOR = "FZ free zone", (0.05, 0.80, 0.55)
SHADOW_MATERIAL, SHADOW_COLOR = "FZ shadow volume", (0.55, 0.10, 0.85)
FREE_ZONE_KIND, SHADOW_KIND = "free_zone", "shadow_volume"
SHADOW_RADIUS_M = 0.004
FREE_ZONE_RADIUS_FRACTION = 0.15  # of the free-zone grid spacing: the points stay apart


def region_names(recording: str, frame: str) -> tuple[str, str]:
    return f"{recording} {frame} free zone", f"{recording} {frame} TSV"  # Blender names: 63 characters


class FZ_OT_compute_regions(JobOperator, bpy.types.Operator):
    """Compute the free zone and the shadow volume of the current frame (around the selected fit, else the scan)"""

    bl_idname = "fz.compute_regions"
    bl_label = "Compute Regions"
    bl_options = {"REGISTER", "UNDO"}

    frame: StringProperty(name="Frame", default="", options={"SKIP_SAVE"},
                          description="Frame (a name or an index); empty: the one at the current frame")

    def make_job(self, context):
        import os

        from ..fz_blender_addon import tasks

        props, ds, rec, name = common.frame_target(context, self.frame)
        params, around = None, None
        body = rig_builder.body_of(context.active_object)
        if body is not None and body.get("fz_recording") == rec:
            slot = rig_builder.frame_slot(body, rig_builder.blender_frame(ds.frames(rec).index(name)))
            if slot is not None:
                params, around = rig_builder.body_params(body, slot), body.name
        self._around = around
        prefs = get_preferences(context)
        model, kwargs = body_model_request(prefs)
        if body is not None and body.get("fz_body_model") and body.get("fz_body_model") != model:
            model, kwargs = body.get("fz_body_model"), (kwargs if body.get("fz_body_model") == "smplx" else {})
        req = tasks.RegionsRequest(
            data_root=os.path.abspath(common.abspath(props.data_root.strip())), recording=rec, frame=name,
            method=props.method, overrides=tuple(tasks.parse_overrides(props.overrides)),
            quality=prefs.quality if prefs else "balanced", body_model=model, body_model_kwargs=kwargs, params=params)
        return f"Regions of {rec} {name}", tasks.regions_work(req)

    def finish(self, context, regions):
        from ..core.errors import FZError

        if len(regions.free_zone) == 0 and len(regions.shadow_volume) == 0:
            raise FZError(f"frame {regions.frame} of {regions.recording}: the free zone and the shadow volume are "
                          "both empty" + (f" ({'; '.join(regions.warnings)})" if regions.warnings else ""))
        scene = context.scene
        props = scene_props(context)
        fz_name, sv_name = region_names(regions.recording, regions.frame)
        old = [o for o in scene.objects if o.get("fz_kind") in (FREE_ZONE_KIND, SHADOW_KIND)
               and o.get("fz_recording") == regions.recording and o.get("fz_frame") == regions.frame]
        made = []
        with convert.Builder(scene) as b:
            coll_name = f"FZ regions {regions.recording}"
            coll = convert.find_collection(scene, coll_name)
            if coll is None:
                coll = convert.new_collection(b, coll_name)
                coll["fz_recording"] = regions.recording
                b.link_collection(coll)
            radius = max(0.002, FREE_ZONE_RADIUS_FRACTION * float(regions.info.get("grid_spacing", 0.03)))
            for name, pts, mat_name, color, kind, r in (
                    (fz_name, regions.free_zone, FREE_ZONE_MATERIAL, FREE_ZONE_COLOR, FREE_ZONE_KIND, radius),
                    (sv_name, regions.shadow_volume, SHADOW_MATERIAL, SHADOW_COLOR, SHADOW_KIND, SHADOW_RADIUS_M)):
                if len(pts) == 0:
                    continue
                mat = convert.material(b, mat_name, color)
                obj = convert.point_cloud_object(b, name, pts, None, mat, radius=r, kind=kind)
                obj["fz_recording"] = regions.recording
                obj["fz_frame"] = regions.frame
                obj["fz_frame_index"] = int(regions.index)
                obj["fz_centre"] = [float(x) for x in regions.centre]
                obj["fz_centre_source"] = regions.centre_source if self._around is None else f"fit {self._around}"
                obj["fz_points"] = int(len(pts))
                b.link_object(obj, coll)
                made.append((obj, name))
        if old:  # replaced: remove the earlier objects of this frame (and their meshes)
            data = [o.data for o in old if o.data is not None and o.data.users <= 1]
            bpy.data.batch_remove([*old, *data])
        for obj, name in made:  # take the plain names the removed objects held
            if obj.name != name:
                obj.name = name
                obj.data.name = name
        apply_region_visibility(scene, props)
        for w in regions.warnings:
            self.report({"WARNING"}, w)
        where = f"around {self._around}" if self._around else "around the scan centroid"
        self.report({"INFO"}, f"Regions of {regions.recording} {regions.frame} {where}: "
                              f"{len(regions.free_zone)} free-zone points, {len(regions.shadow_volume)} shadow-volume points")
        return {"FINISHED"}


CLASSES = (FZ_OT_compute_regions,)
