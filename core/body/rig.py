"""A body fit as an armature: bones, rest and posed bone matrices, skinning weights.

Blender's armature deformation is linear blend skinning: a vertex goes to
``sum_k w_k M_pose[j_k] M_rest[j_k]^-1 v_rest``, with the bones' armature-space rest and posed
matrices. So a body model's skeleton (``model.skeleton(**params)``) maps onto an armature
exactly: rest matrices at the body's rest pose (canonical frame, at the origin), posed
matrices per frame in the world frame, the armature object at the identity (``build_rig``).
``upright`` turns that into what animators and other tools expect: the rest pose upright in
Blender's convention (z up, facing -y, standing on the origin), the posed matrices in armature
space and the placement on the armature object; ``bone_tails`` and ``roll_axis`` give the
bones a direction and a roll. The shape is fixed for an animation (the fit's mean ``betas``):
a changing shape cannot be an armature.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np


@dataclass
class BodyRig:
    """Everything the Blender side needs to build a rigged, animated body. Frames: rest data in
    the canonical frame with the body at the origin; ``posed`` in the world frame; metres.

    bone_names: (J,) names; parents: (J,) parent index, -1 for the root.
    rest: (J, 4, 4) float64 bone matrices at rest (bone y axis = the bone's direction when the
    model defines one). posed: (T, J, 4, 4) float64 per frame.
    rest_vertices: (V, 3) float32; faces: (F, 3) int64.
    weight_index, weights: (V, K) skinning, rows summing to 1.
    betas: (S,) the shape used.
    """

    bone_names: list
    parents: list
    rest: np.ndarray
    posed: np.ndarray
    rest_vertices: np.ndarray
    faces: np.ndarray
    weight_index: np.ndarray
    weights: np.ndarray
    betas: np.ndarray
    placement: np.ndarray = field(default_factory=lambda: np.eye(4))  # (4, 4) armature -> world

    def skin(self, t: int) -> np.ndarray:
        """(V, 3) vertices of frame ``t`` by linear blend skinning, in the frame ``posed`` is in
        (world for ``build_rig``; armature space for ``upright``: ``placement`` maps it to world)."""
        T = self.posed[t] @ np.linalg.inv(self.rest)  # (J, 4, 4)
        v = np.c_[self.rest_vertices, np.ones(len(self.rest_vertices))]
        per = np.einsum("vkab,vb->vka", T[self.weight_index], v)[..., :3]
        return (per * self.weights[..., None]).sum(1)


def build_rig(model, params_seq: list[dict]) -> BodyRig:
    """Rig for a sequence of fitted parameter dicts (each of (1, ...) tensors), with their mean shape."""
    import torch

    if not params_seq:
        raise ValueError("build_rig: no frames")
    betas = torch.stack([p["betas"].reshape(-1) for p in params_seq]).mean(0, keepdim=True)
    skeletons = [model.skeleton(**{**p, "betas": betas}) for p in params_seq]
    first = skeletons[0]
    posed = [sk["posed"][0].double().numpy() for sk in skeletons]
    return BodyRig(
        bone_names=first["bone_names"], parents=first["parents"],
        rest=first["rest"][0].double().numpy(), posed=np.stack(posed),
        rest_vertices=first["rest_vertices"][0].float().numpy(), faces=model.faces.numpy(),
        weight_index=first["weight_index"].numpy(), weights=first["weights"].numpy(),
        betas=betas[0].numpy(),
    )


# -- Blender's convention -------------------------------------------------------------------------
# The body models' canonical frame is y up, facing +z; Blender's (and Rigify's, Mixamo's) is z up,
# facing -y: a rotation by +90 degrees about x.
CANONICAL_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
CANONICAL_FORWARD = np.array([0.0, 0.0, 1.0])


def _root(parents) -> int:
    return next(j for j, p in enumerate(parents) if p < 0)


def rest_to_zup(rig: BodyRig) -> np.ndarray:
    """(4, 4) canonical rest frame -> upright armature space: z up, facing -y, standing on z = 0
    (the rest mesh's lowest vertex) with the root joint above the origin."""
    c = np.eye(4)
    c[:3, :3] = CANONICAL_TO_ZUP
    head = CANONICAL_TO_ZUP @ np.asarray(rig.rest[_root(rig.parents), :3, 3], np.float64)
    floor = float((np.asarray(rig.rest_vertices, np.float64) @ CANONICAL_TO_ZUP.T)[:, 2].min())
    c[:3, 3] = (-head[0], -head[1], -floor)
    return c


def placement_of(rig: BodyRig, t: int = 0) -> np.ndarray:
    """(4, 4) where the armature stands in the world at frame ``t`` of a world-frame rig (world
    z up): on the lowest vertex's height, under the root joint, turned about z to face where the
    root faces (the rest pose faces -y). Rotation about z only, so the armature stays upright."""
    j = _root(rig.parents)
    g = np.asarray(rig.posed[t, j], np.float64) @ np.linalg.inv(np.asarray(rig.rest[j], np.float64))
    fwd = g[:3, :3] @ CANONICAL_FORWARD
    yaw = math.atan2(fwd[0], -fwd[1]) if math.hypot(fwd[0], fwd[1]) > 1e-6 else 0.0
    c, s = math.cos(yaw), math.sin(yaw)
    p = np.eye(4)
    p[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    p[:2, 3] = rig.posed[t, j, :2, 3]
    p[2, 3] = float(rig.skin(t)[:, 2].min())
    return p


def upright(rig: BodyRig, placement: np.ndarray | None = None) -> BodyRig:
    """The rig of a world-frame ``rig`` (``build_rig``) as an animator expects it: the rest pose
    (bones and mesh) upright in armature space (``rest_to_zup``), ``posed`` in armature space,
    and ``placement`` (default ``placement_of(rig, 0)``) the armature object's world matrix.
    ``placement @ skin(t)`` equals the world-frame rig's ``skin(t)``: rest' = C rest, posed' =
    P^-1 posed, so posed' rest'^-1 C = P^-1 posed rest^-1."""
    c = rest_to_zup(rig)
    p = placement_of(rig, 0) if placement is None else np.asarray(placement, np.float64)
    rest_v = np.asarray(rig.rest_vertices, np.float64) @ c[:3, :3].T + c[:3, 3]
    return replace(rig, rest=c[None] @ np.asarray(rig.rest, np.float64),
                   posed=np.linalg.inv(p)[None, None] @ np.asarray(rig.posed, np.float64),
                   rest_vertices=rest_v.astype(np.float32), placement=p)


MIN_BONE_M, LEAF_FRACTION, LEAF_MIN_M = 0.01, 0.5, 0.03


def bone_tails(heads: np.ndarray, parents) -> np.ndarray:
    """(J, 3) tail of each bone for an armature with bone heads ``heads`` (J, 3), metres: at
    the head of the child leading the longest chain (spine over legs at the pelvis); a leaf (or
    a bone whose children all sit on its head) continues its parent's direction, half as long
    (at least 3 cm); a lone root points up (+z)."""
    heads = np.asarray(heads, np.float64)
    J = len(heads)
    kids = [[c for c in range(J) if parents[c] == j] for j in range(J)]
    size = np.ones(J, int)
    for j in sorted(range(J), key=lambda j: -_depth(parents, j)):
        if parents[j] >= 0:
            size[parents[j]] += size[j]
    tails = np.zeros_like(heads)
    done = np.zeros(J, bool)
    for j in sorted(range(J), key=lambda j: _depth(parents, j)):
        far = [c for c in kids[j] if np.linalg.norm(heads[c] - heads[j]) > MIN_BONE_M]
        if far:
            tails[j] = heads[max(far, key=lambda c: size[c])]
        else:
            p = parents[j]
            d = heads[j] - heads[p] if p >= 0 else np.zeros(3)
            if p >= 0 and np.linalg.norm(d) <= MIN_BONE_M and done[p]:
                d = tails[p] - heads[p]
            n = float(np.linalg.norm(d))
            direction = d / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])
            tails[j] = heads[j] + direction * max(LEAF_FRACTION * n, LEAF_MIN_M)
        done[j] = True
    return tails


def _depth(parents, j: int) -> int:
    d = 0
    while parents[j] >= 0:
        j, d = parents[j], d + 1
    return d


def roll_axis(head, tail) -> np.ndarray:
    """(3,) the direction a bone's local z axis is turned towards (Blender's roll): the front
    (-y) for an upright rest pose, or up (+z) for a bone that itself points to the front or back
    (feet, toes). Mirrored bones get mirrored rolls."""
    d = np.asarray(tail, np.float64) - np.asarray(head, np.float64)
    n = float(np.linalg.norm(d))
    if n > 1e-9 and abs(d[1]) / n > 0.8:
        return np.array([0.0, 0.0, 1.0])
    return np.array([0.0, -1.0, 0.0])
