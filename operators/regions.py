"""``fz.compute_regions``: the free zone and the truncated shadow volume of the current frame.

Centred on the selected fitted body (its root joint at the current frame, when the body has a
fit there, and its vertices for the free zone's reach), else on the scan's centroid. The free
zone comes from the provider the method's config names (``core.freezone.from_config.make_provider``:
geometric, or the learned FZNet when configured), the shadow volume from
``core.fit.shadow_volume.truncated_shadow_volume``; both run in a worker thread.

Builds two point objects, world frame, in the collection ``FZ regions <recording>``:
``<recording> f<n> free zone`` (material ``FZ free zone``) and ``<recording> f<n> TSV`` (the
truncated shadow volume, material ``FZ shadow volume``; n: the Blender frame), replacing earlier
ones of the same frame. Each shows at most the panel's "Points shown" of its points (picked at
random, seeded: the free zone has tens of thousands, which would hide the body), drawn at the
panel's point size, and is keyed visible at its own frame only, like the scans. The panel's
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


def region_names(recording: str, frame_number: int) -> tuple[str, str]:
    """Object names of a frame's regions: the recording and the Blender frame (PROX's frame
    names are 30 characters: with the recording's 29 they would pass Blender's 63). The full
    frame name is the objects' ``fz_frame``."""
    return f"{recording} f{frame_number} free zone", f"{recording} f{frame_number} TSV"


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
        number = rig_builder.blender_frame(regions.index)
        fz_name, sv_name = region_names(regions.recording, number)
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
            radius = float(props.region_point_size)
            for name, all_pts, mat_name, color, kind in (
                    (fz_name, regions.free_zone, FREE_ZONE_MATERIAL, FREE_ZONE_COLOR, FREE_ZONE_KIND),
                    (sv_name, regions.shadow_volume, SHADOW_MATERIAL, SHADOW_COLOR, SHADOW_KIND)):
                if len(all_pts) == 0:
                    continue
                pts, _ = convert.subsample(all_pts, int(props.region_points))
                mat = convert.material(b, mat_name, color)
                obj = convert.point_cloud_object(b, name, pts, None, mat, radius=radius, kind=kind)
                convert.key_visible_at(b, obj, number)
                obj["fz_recording"] = regions.recording
                obj["fz_frame"] = regions.frame
                obj["fz_frame_index"] = int(regions.index)
                obj["fz_centre"] = [float(x) for x in regions.centre]
                obj["fz_centre_source"] = regions.centre_source if self._around is None else f"fit {self._around}"
                obj["fz_points"] = int(len(all_pts))  # computed; the object shows ``len(pts)`` of them
                obj["fz_shown_points"] = int(len(pts))
                b.link_object(obj, coll)
                made.append((obj, name))
        if old:  # replaced: remove the earlier objects of this frame (their meshes, visibility keys)
            data = [o.data for o in old if o.data is not None and o.data.users <= 1]
            data += [o.animation_data.action for o in old if o.animation_data and o.animation_data.action]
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
