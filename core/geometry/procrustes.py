"""Similarity Procrustes (Umeyama 1991): the scale, proper rotation and translation that best map
one point set onto another in the least-squares sense, ``Y ~ s R X + t``.

Used by the p.JPE / p.V2V metrics. Any frame, metres (the scale is unitless).
"""
from __future__ import annotations

import numpy as np
import torch

from ..errors import ParameterError


def similarity_procrustes(X, Y) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Align ``X`` (N, 3) to ``Y`` (N, 3) (corresponding rows), numpy float64.

    Minimises sum_i |s R x_i + t - y_i|^2 over s > 0, R in SO(3) (det +1: a reflection is never
    returned; when the best orthogonal map is a reflection the closest proper rotation is used,
    Umeyama's sign correction), t in R^3.
    Returns (s float, R (3, 3), t (3,), X_aligned = s X R^T + t (N, 3)).
    """
    X = np.asarray(X, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    if X.shape != Y.shape or X.ndim != 2 or X.shape[1] != 3 or len(X) == 0:
        raise ParameterError(f"similarity_procrustes: X and Y must both be (N, 3), got "
                             f"{X.shape}, {Y.shape}")
    mx, my = X.mean(0), Y.mean(0)
    Xc, Yc = X - mx, Y - my
    var_x = (Xc ** 2).sum() / len(X)
    R, S, D = _best_rotation(Yc.T @ Xc / len(X))    # of Sigma_yx (3, 3)
    s = float((S * D).sum() / var_x) if var_x > 0 else 1.0
    t = my - s * R @ mx
    return s, R, t, s * X @ R.T + t


def similarity_procrustes_torch(X: torch.Tensor, Y: torch.Tensor):
    """Batched torch variant: ``X``, ``Y`` (B, N, 3) or (N, 3).

    Returns (s (B,), R (B, 3, 3), t (B, 3), X_aligned (B, N, 3)), without the batch axis for
    (N, 3) inputs. Differentiable (through the SVD) when the singular values are distinct.
    """
    if X.shape != Y.shape or X.shape[-1] != 3 or X.dim() not in (2, 3):
        raise ParameterError(f"similarity_procrustes_torch: X and Y must both be (B, N, 3) or "
                             f"(N, 3), got {tuple(X.shape)}, {tuple(Y.shape)}")
    single = X.dim() == 2
    if single:
        X, Y = X[None], Y[None]
    n = X.shape[1]
    mx, my = X.mean(1, keepdim=True), Y.mean(1, keepdim=True)
    Xc, Yc = X - mx, Y - my
    var_x = (Xc ** 2).sum((1, 2)) / n
    cov = Yc.transpose(1, 2) @ Xc / n
    U, S, Vh = torch.linalg.svd(cov)
    sign = torch.sign(torch.linalg.det(U) * torch.linalg.det(Vh))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    D = torch.ones_like(S)
    D = torch.cat([D[:, :2], sign[:, None]], dim=1)
    R = (U * D[:, None, :]) @ Vh
    s = (S * D).sum(1) / var_x.clamp_min(torch.finfo(X.dtype).tiny)
    t = my[:, 0] - s[:, None] * (R @ mx[:, 0, :, None])[..., 0]
    Xa = s[:, None, None] * X @ R.transpose(1, 2) + t[:, None]
    if single:
        return s[0], R[0], t[0], Xa[0]
    return s, R, t, Xa


def rigid_procrustes(X, Y) -> tuple[np.ndarray, np.ndarray]:
    """The proper rotation R (3, 3) and translation t (3,) that best map ``X`` (N, 3) onto ``Y``
    (N, 3) (corresponding rows, N >= 3 not collinear for a unique answer), ``Y ~ X R^T + t``:
    the Kabsch problem, ``similarity_procrustes`` with the scale held at 1. numpy float64."""
    X = np.asarray(X, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    if X.shape != Y.shape or X.ndim != 2 or X.shape[1] != 3 or len(X) == 0:
        raise ParameterError(f"rigid_procrustes: X and Y must both be (N, 3), got {X.shape}, {Y.shape}")
    mx, my = X.mean(0), Y.mean(0)
    R, _, _ = _best_rotation((Y - my).T @ (X - mx))
    return R, my - R @ mx


def _best_rotation(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R, S, D) for a (3, 3) cross-covariance Sigma_yx: the proper rotation R = U diag(D) V^T
    closest to it (Umeyama's sign correction D), and its singular values S."""
    U, S, Vt = np.linalg.svd(cov)
    D = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2] = -1.0
    return (U * D) @ Vt, S, D
