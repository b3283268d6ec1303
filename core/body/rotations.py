"""Rotation helpers shared by the body models (torch, batched, differentiable)."""
from __future__ import annotations

import torch


def axis_angle_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula. ``rotvec`` (..., 3) axis-angle radians -> (..., 3, 3) rotation matrices.

    Differentiable everywhere, including at zero (uses the series expansion near 0).
    """
    theta2 = (rotvec * rotvec).sum(-1, keepdim=True)  # (..., 1)
    small = theta2 < 1e-8
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = theta2_safe.sqrt()
    # sin(t)/t and (1-cos t)/t^2 with their Taylor series near zero
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2_safe)
    x, y, z = rotvec.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(rotvec.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand_as(K)
    return eye + a[..., None] * K + b[..., None] * (K @ K)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 3) axis-angle (not for gradients near pi)."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    flat = R.detach().reshape(-1, 3, 3).cpu().numpy().astype(np.float64)
    rv = Rotation.from_matrix(flat).as_rotvec()
    return torch.as_tensor(rv, dtype=R.dtype, device=R.device).reshape(R.shape[:-2] + (3,))
