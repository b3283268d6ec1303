"""Fitted bodies as Blender data: an armature animated over the fitted frames, a skinned mesh.

Converts a ``core.body.rig.BodyRig`` (and the per-frame fits it came from) into:

* an armature object ``<name> rig`` carrying the body's placement (``core.body.rig.upright``:
  standing under the root joint at frame 1, turned about z to face where the body faces), its
  rest pose upright at the object's origin in Blender's convention (z up, facing -y, feet on
  z = 0); one bone per rig bone, its head at the joint, its tail at the child's head, its roll
  turning the bone's z axis to the front; the model's bone names;
* an action on it, written in bulk (``keyframe_points.add`` + ``foreach_set``): per pose bone
  the quaternion rotation, plus the location of the root (and of any bone that moves), so that
  the armature deforms the rest mesh at Blender frame ``index + 1`` exactly as the fitted body
  model poses it (world frame);
* a mesh object ``<name>`` (the rest mesh, upright, the rig's mean shape baked in) with one vertex group
  per bone from the skinning weights and an Armature modifier, parented to the armature: Blender
  deforms it by linear blend skinning, i.e. to ``rig.skin(t)`` (world frame, metres);
* on the mesh object, custom properties: method, recording, frames, the fitted parameters per
  frame and the metrics per frame (NC, VNC, PM, time) with their means (``fz_metrics``,
  ``fz_metrics_mean``).

Blender frame numbers: recording frame index ``i`` (position in the sorted frame list) is Blender
frame ``i + 1``, everywhere in the extension.
"""
from __future__ import annotations

import math

import bpy
import numpy as np
from mathutils import Matrix

from . import convert
from .convert import TAG

BODY_KIND, RIG_KIND = "body", "rig"
METHOD_COLORS = {  # linear RGB, distinct per method
    "fz-tsv": (0.90, 0.38, 0.08),
    "prox-d": (0.10, 0.35, 0.90),
    "smplify-d": (0.15, 0.65, 0.25),
}
OTHER_COLOR = (0.75, 0.55, 0.80)
MOVING_LOCATION_M = 1e-5  # bones whose pose location exceeds this get location keyframes
FPS = 30  # Kinect recordings
METRIC_KEYS = ("nc", "vnc", "pm", "pm_sq")  # stored per frame on a body (plus time_s)


def blender_frame(index: int) -> int:
    """Blender frame of a recording frame index (0-based position in the sorted frame list)."""
    return int(index) + 1


def recording_index(frame_number: int) -> int:
    return int(frame_number) - 1


# What made a body: Fit Sequence, Fit Body, Compare Methods. Re-running one on the same method
# and recording replaces its own body (``find_result``); the three never replace each other.
SEQUENCE_ROLE, FRAME_ROLE, COMPARE_ROLE = "sequence", "frame", "compare"


def body_name(method: str, recording: str, role: str = SEQUENCE_ROLE, frame_number: int | None = None) -> str:
    """``<method> <recording>`` (a sequence), ``... frame <n>`` (Fit Body), ``... compare <n>``
    (Compare Methods); n: the Blender frame. At most 57 characters with PROX's recording names
    (29) and a 4-digit frame, so ``<name> rig`` stays within Blender's 63."""
    if role == FRAME_ROLE:
        return f"{method} {recording} frame {frame_number}"
    if role == COMPARE_ROLE:
        return f"{method} {recording} compare {frame_number}"
    return f"{method} {recording}"


def find_result(scene, role: str, method: str, recording: str, frame_number: int | None = None):
    """The body a previous run of the same operator made for ``method`` on ``recording`` (and,
    for Compare Methods, the same frame), or None."""
    for o in bodies(scene, recording):
        if o.get("fz_role", SEQUENCE_ROLE) == role and o.get("fz_method") == method and \
                (role != COMPARE_ROLE or int(o.get("fz_role_frame", -1)) == int(frame_number)):
            return o
    return None


def result_blocks(body) -> list:
    """The data-blocks of one body: the body, its rig, their mesh, armature and action."""
    out = [body, body.data]
    rig = rig_of(body)
    if rig is not None:
        out += [rig, rig.data]
        if rig.animation_data is not None and rig.animation_data.action is not None:
            out.append(rig.animation_data.action)
    return [x for x in out if x is not None]


class Replacing:
    """Moves the blocks of bodies being replaced out of the way of the new names (renamed to
    ``~fz old <n>``) for a build; ``done()`` removes them, ``restore()`` gives them their names
    back (the build failed: the scene is as before)."""

    def __init__(self, old_bodies):
        self.blocks = [x for b in old_bodies if b is not None for x in result_blocks(b)]
        self.names = [x.name for x in self.blocks]
        for i, x in enumerate(self.blocks):
            x.name = f"~fz old {i}"

    def restore(self) -> None:
        for x, n in zip(self.blocks, self.names):
            if _alive(x):
                x.name = n

    def done(self) -> None:
        alive = [x for x in self.blocks if _alive(x)]
        if alive:
            bpy.data.batch_remove(alive)
        self.blocks = []


def method_material(b: convert.Builder, method: str):
    return convert.material(b, f"FZ {method}", METHOD_COLORS.get(method, OTHER_COLOR))


# -- finding bodies --------------------------------------------------------------------------
def _alive(obj) -> bool:
    try:
        obj.name  # noqa: B018
        return True
    except ReferenceError:
        return False


def body_of(obj):
    """The body mesh object of ``obj`` (the body itself, or its rig), or None."""
    if obj is None or not _alive(obj):
        return None
    kind = obj.get(TAG)
    if kind == BODY_KIND:
        return obj
    if kind == RIG_KIND:
        return next((c for c in obj.children if c.get(TAG) == BODY_KIND), None)
    return None


def rig_of(body):
    p = body.parent if body is not None else None
    return p if p is not None and p.get(TAG) == RIG_KIND else None


def bodies(scene, recording: str | None = None) -> list:
    """Body objects in ``scene`` (of ``recording`` when given), by name."""
    out = [o for o in scene.objects if o.get(TAG) == BODY_KIND
           and (recording is None or o.get("fz_recording") == recording)]
    return sorted(out, key=lambda o: o.name)


def frame_numbers(body) -> list[int]:
    return [int(f) for f in body.get("fz_frame_numbers", [])]


def frame_slot(body, frame_number: int) -> int | None:
    """Position of Blender frame ``frame_number`` among the body's fitted frames, or None."""
    nums = frame_numbers(body)
    return nums.index(int(frame_number)) if int(frame_number) in nums else None


def body_params(body, slot: int | None = None) -> dict:
    """The fitted parameters stored on a body: name -> (T, n) float32, or (1, n) at ``slot``."""
    params, dims = body.get("fz_params"), body.get("fz_param_dims")
    if params is None or dims is None:
        return {}
    out = {}
    for k in params.keys():
        n = int(dims[k])
        a = np.asarray(params[k], np.float32).reshape(-1, n)
        out[k] = a[slot:slot + 1] if slot is not None else a
    return out


def body_metrics(body) -> dict:
    """name -> (T,) float64 per-frame metrics stored on a body (nan where missing)."""
    m = body.get("fz_metrics")
    return {k: np.asarray(m[k], np.float64) for k in m.keys()} if m is not None else {}


# -- building ----------------------------------------------------------------------------------
def _selected(view_layer) -> list:
    return [o for o in view_layer.objects if o.select_get(view_layer=view_layer)]


def _create_bones(context, arm_obj, rig) -> list[str]:
    """Edit bones of an upright ``rig`` (``core.body.rig.upright``): heads at the rest joints,
    tails towards the children (``bone_tails``), the roll turning each bone's z axis to the
    front (``roll_axis``), parents. Returns the bones' names as Blender made them. Enters Edit
    mode on ``arm_obj`` alone (temporarily linked to the scene) and leaves it; the user's
    selection and active object are restored."""
    from ..core.body.rig import bone_tails, roll_axis

    view_layer = context.view_layer
    coll = context.scene.collection
    coll.objects.link(arm_obj)
    prev_active = view_layer.objects.active
    prev_sel = _selected(view_layer)
    heads = np.asarray(rig.rest, np.float64)[:, :3, 3]
    tails = bone_tails(heads, rig.parents)
    try:
        for o in prev_sel:
            o.select_set(False, view_layer=view_layer)
        view_layer.objects.active = arm_obj
        arm_obj.select_set(True, view_layer=view_layer)
        bpy.ops.object.mode_set(mode="EDIT")
        try:
            ebs = arm_obj.data.edit_bones
            made = []
            for j, name in enumerate(rig.bone_names):
                eb = ebs.new(str(name))
                eb.head = tuple(heads[j])
                eb.tail = tuple(tails[j])
                eb.align_roll(tuple(roll_axis(heads[j], tails[j])))
                made.append(eb)
            for j, p in enumerate(rig.parents):
                if p >= 0:
                    made[j].parent = made[p]
                    made[j].use_connect = False
            names = [eb.name for eb in made]
        finally:
            bpy.ops.object.mode_set(mode="OBJECT")
    finally:
        coll.objects.unlink(arm_obj)
        for o in prev_sel:
            if _alive(o) and o.name in view_layer.objects:
                o.select_set(True, view_layer=view_layer)
        if prev_active is not None and _alive(prev_active) and prev_active.name in view_layer.objects:
            view_layer.objects.active = prev_active
    return names


def pose_channels(rest_blender: np.ndarray, parents, posed: np.ndarray):
    """Pose-bone channels reproducing armature-space matrices ``posed`` (T, J, 4, 4).

    Blender: pose[j] = pose[parent] @ rest[parent]^-1 @ rest[j] @ basis[j] (root: rest @ basis),
    so basis = rest[j]^-1 @ rest[p] @ pose[p]^-1 @ pose[j]. Returns (quaternions (T, J, 4) wxyz,
    hemisphere-continuous over T; locations (T, J, 3); scales (T, J, 3))."""
    T, J = posed.shape[:2]
    inv_rest = np.linalg.inv(rest_blender)
    basis = np.empty_like(posed)
    inv_posed = np.linalg.inv(posed)
    for j, p in enumerate(parents):
        if p < 0:
            basis[:, j] = inv_rest[j] @ posed[:, j]
        else:
            basis[:, j] = (inv_rest[j] @ rest_blender[p])[None] @ inv_posed[:, p] @ posed[:, j]
    lin = basis[:, :, :3, :3]
    scales = np.linalg.norm(lin, axis=2)  # column norms
    rot = lin / np.where(scales > 1e-12, scales, 1.0)[:, :, None, :]
    quats = np.empty((T, J, 4))
    for t in range(T):
        for j in range(J):
            quats[t, j] = tuple(Matrix(rot[t, j].tolist()).to_quaternion())
    for t in range(1, T):
        flip = np.einsum("jk,jk->j", quats[t], quats[t - 1]) < 0
        quats[t, flip] *= -1.0
    return quats, basis[:, :, :3, 3].copy(), scales


def _interp_value(name: str) -> int:
    return bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items[name].value


def _channelbag(action, obj):
    try:
        from bpy_extras.anim_utils import action_get_channelbag_for_slot
    except ImportError:
        return None
    slot = getattr(obj.animation_data, "action_slot", None)
    return action_get_channelbag_for_slot(action, slot) if slot is not None else None


def _fcurve(action, obj, data_path: str, index: int, group: str, groups: dict):
    if hasattr(action, "fcurve_ensure_for_datablock"):  # Blender 4.4+ (layered actions)
        fc = action.fcurve_ensure_for_datablock(obj, data_path, index=index)
        bag = groups.get("__bag__")
        if bag is None:
            bag = groups["__bag__"] = _channelbag(action, obj) or False
        if bag:
            if group not in groups:
                groups[group] = bag.groups.new(group)
            fc.group = groups[group]
        return fc
    return action.fcurves.new(data_path, index=index, action_group=group)


def write_keyframes(action, obj, data_path: str, frames, values, group: str, groups: dict, linear: int) -> None:
    """One F-curve per component of ``values`` (T, C), keyed at ``frames`` (T,), in bulk."""
    frames = np.asarray(frames, np.float32)
    values = np.asarray(values, np.float32).reshape(len(frames), -1)
    n = len(frames)
    for c in range(values.shape[1]):
        fc = _fcurve(action, obj, data_path, c, group, groups)
        kp = fc.keyframe_points
        kp.add(n)
        co = np.empty(2 * n, np.float32)
        co[0::2], co[1::2] = frames, values[:, c]
        kp.foreach_set("co", co)
        kp.foreach_set("interpolation", np.full(n, linear, np.int32))
        fc.update()


def _float_list(values) -> list[float]:
    return [float(v) if v is not None and math.isfinite(float(v)) else float("nan") for v in values]


def _metric_value(metrics: dict, key: str) -> float:
    v = metrics.get(key)
    try:
        v = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return v if math.isfinite(v) else float("nan")


def store_fit_properties(obj, method, recording, scene_name, data_root, model_name, fits, rig) -> None:
    """Custom properties of a body: what was fitted and how well (per frame and mean)."""
    import uuid

    obj["fz_uid"] = uuid.uuid4().hex  # one per build: an export folder knows which body it holds
    obj["fz_method"] = method
    obj["fz_recording"] = recording
    obj["fz_scene"] = scene_name
    obj["fz_data_root"] = str(data_root)
    obj["fz_body_model"] = model_name
    obj["fz_frames"] = [f.name for f in fits]
    obj["fz_frame_numbers"] = [blender_frame(f.index) for f in fits]
    obj["fz_flags"] = [",".join(f.flags) for f in fits]
    obj["fz_status"] = [f.status for f in fits]
    keys = sorted(fits[0].params)
    obj["fz_params"] = {k: np.concatenate([np.asarray(f.params[k], np.float32).reshape(-1) for f in fits]).tolist()
                        for k in keys}
    obj["fz_param_dims"] = {k: int(np.asarray(fits[0].params[k]).size) for k in keys}
    obj["fz_rig_betas"] = np.asarray(rig.betas, np.float64).reshape(-1).tolist()
    extra = sorted({k for f in fits for k, v in f.metrics.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
                   - set(METRIC_KEYS))
    metrics = {k: _float_list([_metric_value(f.metrics, k) for f in fits]) for k in (*METRIC_KEYS, *extra)}
    metrics["time_s"] = _float_list([f.seconds for f in fits])
    obj["fz_metrics"] = metrics
    means = {}
    for k, vals in metrics.items():
        a = np.asarray(vals, np.float64)
        means[k] = float(np.nanmean(a)) if np.isfinite(a).any() else float("nan")
    obj["fz_metrics_mean"] = means


def build_body(b: convert.Builder, context, rig, fits, method: str, recording: str, scene_name: str,
               data_root: str, model_name: str, name: str | None = None, material=None, offset=None):
    """Build (unlinked, through ``b``) the rig and mesh of one fitted body; returns
    (rig object, body object). ``fits``: the ``tasks.FrameFit`` list ``rig`` was built from,
    in order. ``offset``: (3,) metres, the rig object's location (side-by-side views)."""
    from ..core.body.rig import upright

    name = name or body_name(method, recording)
    rig = upright(rig)  # rest pose upright at the origin; the placement on the armature object
    T, J = rig.posed.shape[:2]
    if len(fits) != T:
        raise ValueError(f"body '{name}': {len(fits)} fits for a rig of {T} frames")
    arm = b.track(bpy.data.armatures.new(f"{name} rig"))
    arm[TAG] = RIG_KIND
    arm.display_type = "STICK"
    arm_obj = convert.new_object(b, f"{name} rig", arm, RIG_KIND)
    arm_obj.show_in_front = True
    names = _create_bones(context, arm_obj, rig)
    rest_bl = np.array([np.array(arm.bones[n].matrix_local, np.float64) for n in names])
    # Blender's bones point at their children, the model's need not: the same skinning maps
    # (posed rest^-1) expressed on Blender's rest matrices
    to_bl = np.linalg.inv(np.asarray(rig.rest, np.float64)) @ rest_bl
    quats, locs, scales = pose_channels(rest_bl, rig.parents, np.asarray(rig.posed, np.float64) @ to_bl[None])

    frames = [blender_frame(f.index) for f in fits]
    action = b.track(bpy.data.actions.new(f"{name} action"))
    action[TAG] = "action"
    arm_obj.animation_data_create()
    arm_obj.animation_data.action = action
    linear = _interp_value("LINEAR")
    groups: dict = {}
    keyed_location, keyed_scale = [], []
    for j, bone in enumerate(names):
        pb = arm_obj.pose.bones[bone]
        pb.rotation_mode = "QUATERNION"
        path = f'pose.bones["{bpy.utils.escape_identifier(bone)}"]'
        write_keyframes(action, arm_obj, f"{path}.rotation_quaternion", frames, quats[:, j], bone, groups, linear)
        pb.rotation_quaternion = quats[0, j].tolist()
        if rig.parents[j] < 0 or np.abs(locs[:, j]).max() > MOVING_LOCATION_M:
            write_keyframes(action, arm_obj, f"{path}.location", frames, locs[:, j], bone, groups, linear)
            keyed_location.append(bone)
        pb.location = locs[0, j].tolist()
        if np.abs(scales[:, j] - 1.0).max() > 1e-4:
            write_keyframes(action, arm_obj, f"{path}.scale", frames, scales[:, j], bone, groups, linear)
            pb.scale = scales[0, j].tolist()
            keyed_scale.append(bone)
    arm_obj["fz_keyed_location"] = keyed_location
    arm_obj["fz_method"] = method
    arm_obj["fz_recording"] = recording

    body = convert.mesh_object(b, name, rig.rest_vertices, rig.faces, material, kind=BODY_KIND)
    mesh = body.data
    mesh.polygons.foreach_set("use_smooth", np.ones(len(mesh.polygons), bool))
    mesh.update()
    groups_v = [body.vertex_groups.new(name=n) for n in names]
    widx, w = np.asarray(rig.weight_index), np.asarray(rig.weights, np.float64)
    for v in range(len(widx)):
        for k in range(widx.shape[1]):
            if w[v, k] > 0.0:
                groups_v[int(widx[v, k])].add([v], float(w[v, k]), "ADD")
    mod = body.modifiers.new("Armature", "ARMATURE")
    mod.object = arm_obj
    mod.use_vertex_groups = True
    mod.use_deform_preserve_volume = False
    body.parent = arm_obj
    world = np.array(rig.placement, np.float64)
    if offset is not None:
        world[:3, 3] += np.asarray(offset, np.float64)
    arm_obj.matrix_world = Matrix(world.tolist())
    arm_obj["fz_offset"] = [float(x) for x in (offset if offset is not None else (0.0, 0.0, 0.0))]
    store_fit_properties(body, method, recording, scene_name, data_root, model_name, fits, rig)
    return arm_obj, body


def set_frame_range(b: convert.Builder, scene, frame_numbers_: list[int]) -> None:
    """Scene frame range = the fitted frames (30 fps, the Kinect's), applied at commit."""
    if not frame_numbers_:
        return
    lo, hi = min(frame_numbers_), max(frame_numbers_)
    if hi > lo:
        b.set_later(scene, "frame_start", lo)
        b.set_later(scene, "frame_end", hi)
        b.set_later(scene.render, "fps", FPS)
        b.set_later(scene.render, "fps_base", 1.0)


def select_only(context, objects, active=None) -> None:
    """Make ``objects`` the selection (``active`` the active object) in the view layer."""
    view_layer = context.view_layer
    for o in _selected(view_layer):
        o.select_set(False, view_layer=view_layer)
    for o in objects:
        if o.name in view_layer.objects:
            o.select_set(True, view_layer=view_layer)
    if active is not None and active.name in view_layer.objects:
        view_layer.objects.active = active
