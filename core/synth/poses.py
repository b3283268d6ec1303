"""Scene-appropriate body poses and their placement on a support, without penetration.

Poses are dicts joint name -> axis-angle (3,) in the canonical frame's axes (x = body left,
y = up, z = forward; see ``core/body/joint_limits.py`` for the directions): +x on a knee
flexes it, -x on a hip or shoulder brings the limb forward, +x on a spine joint bends forward,
+z on the left shoulder raises the left arm sideways (-z for the right one).
"""
from __future__ import annotations

import numpy as np
import torch

from ..fit.plausibility import rest_height

# The synthetic people's rest heights, metres. Inside the plausibility check's default range
# (``PlausibilityConfig.height_range``, 0.9-2.2 m) by 0.1 m on each side, so that the check never
# calls a true body implausible and a good fit of a person at either end (a few centimetres off
# in height) still passes it. Anny's phenotype box alone spans 0.45-2.44 m.
HEIGHT_RANGE = (1.0, 2.1)


def draw_betas(model, rng) -> torch.Tensor:
    """(1, n) float32 betas drawn uniformly in [-0.45, 0.45] each (Anny: 90 % of its phenotype
    range), before ``within_height``."""
    return torch.tensor(rng.uniform(-0.45, 0.45, size=(1, model.num_betas)), dtype=torch.float32)


def within_height(model, betas: torch.Tensor, lo: float, hi: float, steps: int = 24) -> torch.Tensor:
    """``betas`` (1, n) float32 if the rest height is within [lo, hi] metres; otherwise the betas
    moved towards the mean shape (zero betas, whose height must be inside the range), scaled by
    the largest factor in [0, 1] that brings the height inside, found by bisection. Deterministic:
    no random draw, so the rest of a recording's stream is not shifted by it."""
    if lo <= rest_height(model, betas) <= hi:
        return betas
    if not lo <= rest_height(model, torch.zeros_like(betas)) <= hi:
        raise ValueError(f"the model's mean shape is outside the height range {lo}-{hi} m")
    inside, outside = 0.0, 1.0
    for _ in range(steps):
        mid = 0.5 * (inside + outside)
        if lo <= rest_height(model, betas * mid) <= hi:
            inside = mid
        else:
            outside = mid
    return betas * inside


def _arms(rng, style: str) -> dict:
    """Arm poses: 'sides', 'lap', 'table', 'reach', 'phone', 'crossed'."""
    p = {}
    for side, s in (("left", 1.0), ("right", -1.0)):
        if style == "sides":
            p[f"{side}_shoulder"] = [rng.uniform(-0.2, 0.2), 0.0, s * rng.uniform(-0.7, -0.4)]
            p[f"{side}_elbow"] = [-0.1, -s * 0.1, 0.0]
        elif style == "lap":
            p[f"{side}_shoulder"] = [rng.uniform(-0.6, -0.3), 0.0, s * rng.uniform(-0.6, -0.4)]
            p[f"{side}_elbow"] = list(np.array([-0.7, -s * 0.7, 0.0]) * rng.uniform(0.8, 1.3))
        elif style == "table":
            p[f"{side}_shoulder"] = [rng.uniform(-1.1, -0.7), 0.0, s * rng.uniform(-0.5, -0.2)]
            p[f"{side}_elbow"] = list(np.array([-0.7, -s * 0.7, 0.0]) * rng.uniform(1.0, 1.6))
        elif style == "crossed":
            p[f"{side}_shoulder"] = [rng.uniform(-0.6, -0.4), 0.0, s * -0.6]
            p[f"{side}_elbow"] = list(np.array([-0.5, -s * 0.9, 0.0]) * rng.uniform(1.3, 1.6))
    if style == "reach":  # one arm reaches forward, the other rests
        side, s = (("left", 1.0), ("right", -1.0))[int(rng.integers(2))]
        other, so = ("right", -1.0) if side == "left" else ("left", 1.0)
        p[f"{side}_shoulder"] = [rng.uniform(-1.6, -1.1), 0.0, s * rng.uniform(-0.3, 0.2)]
        p[f"{side}_elbow"] = list(np.array([-0.7, -s * 0.7, 0.0]) * rng.uniform(0.0, 0.5))
        p[f"{other}_shoulder"] = [rng.uniform(-0.5, -0.2), 0.0, so * -0.5]
        p[f"{other}_elbow"] = list(np.array([-0.7, -so * 0.7, 0.0]) * rng.uniform(0.6, 1.2))
    if style == "phone":
        p["left_shoulder"] = [-0.5, 0.0, -0.55]
        p["left_elbow"] = [-1.4, -1.4, 0.0]
        p["right_shoulder"] = [-0.2, 0.0, 0.55]
        p["right_elbow"] = [-0.3, 0.3, 0.0]
    return p


def _spine(rng, bend: float = 0.0) -> dict:
    p = {}
    for j in ("spine1", "spine2", "spine3", "spine4", "spine5"):
        p[j] = [bend / 5 + rng.normal(0, 0.03), rng.normal(0, 0.04), rng.normal(0, 0.03)]
    p["neck"] = [rng.normal(0.05, 0.1), rng.normal(0, 0.25), rng.normal(0, 0.05)]
    p["head"] = [rng.normal(0.0, 0.1), rng.normal(0, 0.15), rng.normal(0, 0.05)]
    return p


def sitting(rng) -> dict:
    hip = -rng.uniform(1.35, 1.65)
    p = {
        "left_hip": [hip + rng.normal(0, 0.05), rng.normal(0, 0.1), rng.uniform(0.0, 0.2)],
        "right_hip": [hip + rng.normal(0, 0.05), rng.normal(0, 0.1), -rng.uniform(0.0, 0.2)],
        "left_knee": [rng.uniform(1.2, 1.8), 0.0, 0.0],
        "right_knee": [rng.uniform(1.2, 1.8), 0.0, 0.0],
        "left_ankle": [rng.normal(0, 0.1), 0.0, 0.0],
        "right_ankle": [rng.normal(0, 0.1), 0.0, 0.0],
    }
    p.update(_spine(rng, bend=rng.uniform(-0.1, 0.35)))
    p.update(_arms(rng, str(rng.choice(["lap", "table", "reach", "phone", "crossed", "sides"]))))
    return p


def lying(rng) -> dict:
    knee = rng.uniform(0.0, 0.6)
    p = {
        "left_hip": [-knee / 2 + rng.normal(0, 0.05), rng.normal(0, 0.1), rng.uniform(0.0, 0.25)],
        "right_hip": [-knee / 2 + rng.normal(0, 0.05), rng.normal(0, 0.1), -rng.uniform(0.0, 0.25)],
        "left_knee": [knee + rng.uniform(0, 0.2), 0.0, 0.0],
        "right_knee": [knee + rng.uniform(0, 0.2), 0.0, 0.0],
    }
    p.update(_spine(rng, bend=0.0))
    p.update(_arms(rng, str(rng.choice(["sides", "lap", "crossed"]))))
    return p


def standing(rng) -> dict:
    p = {
        "left_hip": [rng.normal(0, 0.08), rng.normal(0, 0.1), rng.uniform(0.0, 0.12)],
        "right_hip": [rng.normal(0, 0.08), rng.normal(0, 0.1), -rng.uniform(0.0, 0.12)],
        "left_knee": [rng.uniform(0.0, 0.2), 0.0, 0.0],
        "right_knee": [rng.uniform(0.0, 0.2), 0.0, 0.0],
    }
    lean = rng.uniform(0.0, 0.6) if rng.random() < 0.4 else 0.0  # sometimes leaning over the table
    p.update(_spine(rng, bend=lean))
    p.update(_arms(rng, str(rng.choice(["sides", "reach", "phone", "crossed", "table"]))))
    return p


POSE_KINDS = {"sit": sitting, "lie": lying, "stand": standing}


def pose_vector(model, pose: dict) -> torch.Tensor:
    """(1, 3 J) body_pose tensor from a joint -> axis-angle dict (other joints at rest)."""
    bp = torch.zeros(1, 3 * model.num_body_joints)
    names = model.body_joint_names
    for j, rv in pose.items():
        if j in names:
            i = names.index(j)
            bp[0, 3 * i:3 * i + 3] = torch.tensor(np.asarray(rv, np.float32))
    return bp


def orientation(kind: str, facing: np.ndarray, rng) -> np.ndarray:
    """(3, 3) rotation canonical -> world (z up) for a body on a support of ``kind``.

    Upright kinds face ``facing``; 'lie' puts the head towards -facing (the headboard), the
    front up (on the back) or sideways (on a side)."""
    f = np.asarray(facing, float)
    z = np.array([0.0, 0.0, 1.0])
    if kind == "lie":
        up = -f  # canonical y (head direction)
        if rng.random() < 0.6:
            front = z
        else:
            front = np.cross(z, f) * (1 if rng.random() < 0.5 else -1)
        left = np.cross(up, front)
        return np.stack([left, up, front], axis=1)
    left = np.cross(z, f)
    return np.stack([left, z, f], axis=1)


def axis_angle(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def place_body(model, scene, support, rng, max_tries: int = 6, tol: float = 0.01):
    """Pose and place a body on ``support`` without penetrating the scene.

    Returns (params dict of (1, ...) float32 tensors, world-frame vertices (V, 3) numpy,
    max penetration in metres), or None if no placement within ``tol`` was found.
    Resting contact: the body's lowest supported part touches the support top (z). The shape is
    ``draw_betas``, kept to ``HEIGHT_RANGE``.
    """
    betas = within_height(model, draw_betas(model, rng), *HEIGHT_RANGE)
    for _ in range(max_tries):
        pose = POSE_KINDS[support.kind](rng)
        R = orientation(support.kind, support.facing, rng)
        go = torch.tensor(axis_angle(R)[None], dtype=torch.float32)
        for knee_delta in (0.0, -0.25, 0.25, -0.5):
            p = dict(pose)
            if support.kind == "sit":
                for k in ("left_knee", "right_knee"):
                    p[k] = [p[k][0] + knee_delta, 0.0, 0.0]
            bp = pose_vector(model, p)
            with torch.no_grad():
                v0 = model(global_orient=go, body_pose=bp, betas=betas, transl=torch.zeros(1, 3)).vertices[0].numpy()
            base = _rest_offset(model, v0, support, rng)
            for extra in _nudges(support):
                t = base + extra
                v = v0 + t
                sd = scene.sdf(v)
                pen = float(max(0.0, -sd.min()))
                if pen <= tol:
                    params = {"global_orient": go, "body_pose": bp, "betas": betas,
                              "transl": torch.tensor(t[None], dtype=torch.float32)}
                    return params, v, pen
    return None


def _rest_offset(model, v: np.ndarray, support, rng) -> np.ndarray:
    """Translation (3,) that puts vertices ``v`` (world orientation, at the origin) on the support."""
    c = np.asarray(support.centre, float)
    f = np.asarray(support.facing, float)
    across = np.array([-f[1], f[0], 0.0])
    up = np.array([0.0, 0.0, 1.0])

    def centred_across(margin):
        lateral = rng.uniform(-1, 1) * max(0.0, support.extent[1] - margin)
        return across * (c @ across + lateral - (v @ across).mean())

    if support.kind == "sit":
        seat_parts = np.concatenate([model.parts["gluteus"].numpy(), model.parts["thighs"].numpy()])
        z = c[2] - v[seat_parts, 2].min() + 0.003
        rear = (v[np.concatenate([model.parts["gluteus"].numpy(), model.parts["back"].numpy()])] @ f).min()
        back = support.back if np.isfinite(support.back) else support.extent[0]  # no backrest: the seat's rear edge
        along = (c @ f - back + rng.uniform(0.02, 0.07)) - rear
        return f * along + centred_across(0.3) + up * z
    if support.kind == "lie":
        z = c[2] - v[:, 2].min() + 0.003
        head_end = (v @ -f).max()  # the body's extent towards the headboard
        shift = (c @ -f + support.extent[0] - 0.08) - head_end
        return -f * shift + centred_across(0.4) + up * z
    z = -v[:, 2].min() + 0.003  # standing: feet on the floor
    return np.array([c[0] - v[:, 0].mean(), c[1] - v[:, 1].mean(), z])


def _nudges(support):
    """Small offsets tried in turn to resolve a penetration (forward, up, sideways)."""
    f = np.asarray(support.facing, float)
    out = [np.zeros(3)]
    for fwd in (0.02, 0.04, 0.07, 0.1):
        out.append(f * fwd)
    for up in (0.01, 0.02, 0.035):
        out.append(np.array([0.0, 0.0, up]))
        out.append(f * 0.04 + np.array([0.0, 0.0, up]))
    return out
