"""An analytic pose prior that needs no licensed data.

``pose_prior`` = a weighted pull towards the neutral (rest) pose + a steep quadratic penalty on
the part of each joint rotation beyond its anatomical limits (``joint_limits``).
``bending_prior`` = SMPLify's elbow/knee term, exp(sign * theta)^2 summed over the bending
joints, which discourages hyper-extension.
"""
from __future__ import annotations

import torch


def pose_prior(body_pose: torch.Tensor, limits: torch.Tensor, limit_weight: float = 100.0,
               joint_weights: torch.Tensor | None = None) -> torch.Tensor:
    """(B,) prior energy.

    body_pose: (B, 3 J) axis-angle, radians. limits: (J, 3, 2) radians [lower, upper].
    joint_weights: optional (J,) weights of the neutral pull (default 1).
    """
    theta = body_pose.reshape(body_pose.shape[0], -1, 3)
    lo, hi = limits[..., 0], limits[..., 1]
    excess = torch.relu(theta - hi) + torch.relu(lo - theta)
    pull = theta.pow(2).sum(-1)
    if joint_weights is not None:
        pull = pull * joint_weights
    return pull.sum(-1) + limit_weight * excess.pow(2).sum((1, 2))


def bending_prior(body_pose: torch.Tensor, bend_joints: dict[str, tuple[int, int, float]]) -> torch.Tensor:
    """(B,) sum over elbows/knees of exp(sign * theta[axis])^2 (see ``BodyModel.bend_joints``)."""
    theta = body_pose.reshape(body_pose.shape[0], -1, 3)
    total = theta.new_zeros(theta.shape[0])
    for j, axis, sign in bend_joints.values():
        total = total + torch.exp(sign * theta[:, j, axis]).pow(2)
    return total
