"""A body fit as an armature: bones, rest and posed bone matrices, skinning weights.

Blender's armature deformation is linear blend skinning: a vertex goes to
``sum_k w_k M_pose[j_k] M_rest[j_k]^-1 v_rest``, with the bones' armature-space rest and posed
matrices. So a body model's skeleton (``model.skeleton(**params)``) maps onto an armature
exactly: rest matrices at the body's rest pose (canonical frame, at the origin), posed
matrices per frame in the world frame, the armature object at the identity. The shape is
fixed for an animation (the fit's mean ``betas``): a changing shape cannot be an armature.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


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

    def skin(self, t: int) -> np.ndarray:
        """(V, 3) vertices of frame ``t`` by linear blend skinning (what Blender will show)."""
        T = self.posed[t] @ np.linalg.inv(self.rest)  # (J, 4, 4)
        v = np.c_[self.rest_vertices, np.ones(len(self.rest_vertices))]
        per = np.einsum("vkab,vb->vka", T[self.weight_index], v)[..., :3]
        return (per * self.weights[..., None]).sum(1)


def build_rig(model, params_seq: list[dict]) -> BodyRig:
    """Rig for a sequence of fitted parameter dicts (each of (1, ...) tensors), with their mean shape."""
    if not params_seq:
        raise ValueError("build_rig: no frames")
    betas = torch.stack([p["betas"].reshape(-1) for p in params_seq]).mean(0, keepdim=True)
    posed = []
    first = None
    for p in params_seq:
        q = {k: v for k, v in p.items()}
        q["betas"] = betas
        sk = model.skeleton(**q)
        first = first or sk
        posed.append(sk["posed"][0].double().numpy())
    return BodyRig(
        bone_names=first["bone_names"], parents=first["parents"],
        rest=first["rest"][0].double().numpy(), posed=np.stack(posed),
        rest_vertices=first["rest_vertices"][0].float().numpy(), faces=model.faces.numpy(),
        weight_index=first["weight_index"].numpy(), weights=first["weights"].numpy(),
        betas=betas[0].numpy(),
    )
