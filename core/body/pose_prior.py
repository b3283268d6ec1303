"""An analytic pose prior that needs no licensed data.

``pose_prior`` = a weighted pull towards the neutral (rest) pose + a steep quadratic penalty on
the part of each joint rotation beyond its anatomical limits (``joint_limits``). Given
``leg_modes``, each leg is pulled towards the nearest of rest and those modes instead (a max-mixture,
as SMPLify's mixture prior takes its best component): a seated leg then costs as little as a
straight one.
``bending_prior`` = SMPLify's elbow/knee term, exp(sign * theta)^2 summed over the bending
joints, which discourages hyper-extension.
"""
from __future__ import annotations

import torch


def pose_prior(body_pose: torch.Tensor, limits: torch.Tensor, limit_weight: float = 100.0,
               joint_weights: torch.Tensor | None = None, leg_modes: torch.Tensor | None = None,
               leg_joints: torch.Tensor | None = None) -> torch.Tensor:
    """(B,) prior energy.

    body_pose: (B, 3 J) axis-angle, radians. limits: (J, 3, 2) radians [lower, upper].
    joint_weights: optional (J,) weights of the neutral pull (default 1).
    leg_joints: optional (L, K) int64 joint indices, one row per leg (e.g. hip, knee), and
    leg_modes: (M, K, 3) radians, M poses of such a leg besides rest: each leg's pull is then
    the smallest of its pull towards rest and towards each mode.
    """
    theta = body_pose.reshape(body_pose.shape[0], -1, 3)
    lo, hi = limits[..., 0], limits[..., 1]
    excess = torch.relu(theta - hi) + torch.relu(lo - theta)
    pull = theta.pow(2).sum(-1)
    if joint_weights is not None:
        pull = pull * joint_weights
    total = pull.sum(-1)
    if leg_modes is not None and leg_joints is not None and len(leg_modes) and len(leg_joints):
        legs = theta[:, leg_joints]                                              # (B, L, K, 3)
        to_mode = (legs[:, :, None] - leg_modes[None, None]).pow(2).sum(-1)      # (B, L, M, K)
        if joint_weights is not None:
            to_mode = to_mode * joint_weights[leg_joints][None, :, None]
        at_rest = pull[:, leg_joints].sum(-1)                                    # (B, L)
        best = torch.minimum(at_rest, to_mode.sum(-1).min(-1).values)
        total = total - at_rest.sum(-1) + best.sum(-1)
    return total + limit_weight * excess.pow(2).sum((1, 2))


def bending_prior(body_pose: torch.Tensor, bend_joints: dict[str, tuple[int, int, float]]) -> torch.Tensor:
    """(B,) sum over elbows/knees of exp(sign * theta[axis])^2 (see ``BodyModel.bend_joints``)."""
    theta = body_pose.reshape(body_pose.shape[0], -1, 3)
    total = theta.new_zeros(theta.shape[0])
    for j, axis, sign in bend_joints.values():
        total = total + torch.exp(sign * theta[:, j, axis]).pow(2)
    return total
