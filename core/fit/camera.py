"""The fixed colour camera of a fit: world frame -> colour-camera frame -> colour pixels.

PROX fits with a plain pinhole camera (no distortion) on the Kinect colour intrinsics
(fx 1060.53, fy 1060.38, cx 951.30, cy 536.77 for the real sensor); here they are read from
``calibration/Color.json``. Pixels are in the mirrored colour image frame PROX's keypoints and
calibration use, so no extra flip happens anywhere.

Frames: world (scene, z up for PROX), colour camera (OpenCV: x right, y down, z forward), metres.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ..errors import ParameterError

# The real PROX Kinect colour intrinsics (used when no calibration is given).
PROX_COLOR: dict[str, Any] = dict(fx=1060.53, fy=1060.38, cx=951.30, cy=536.77, width=1920, height=1080)


@dataclass(eq=False)
class Camera:
    """Pinhole colour camera.

    fx, fy, cx, cy: pixels. width, height: image size, pixels.
    cam2world: (4, 4) float64, colour-camera frame -> world frame.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    cam2world: np.ndarray
    _cache: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        self.cam2world = np.asarray(self.cam2world, dtype=np.float64).reshape(4, 4)
        if not np.all(np.isfinite(self.cam2world)):
            raise ParameterError("camera: cam2world has non-finite values")

    @classmethod
    def from_calibration(cls, calibration, cam2world) -> "Camera":
        """From a ``core.data.Calibration`` (its colour intrinsics) and a (4, 4) cam2world."""
        ci = calibration.color_intrinsics
        return cls(ci.fx, ci.fy, ci.cx, ci.cy, ci.width, ci.height, cam2world)

    @classmethod
    def prox_default(cls, cam2world) -> "Camera":
        """PROX's Kinect colour intrinsics with the given (4, 4) cam2world."""
        return cls(cam2world=cam2world, **PROX_COLOR)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def world2cam(self) -> np.ndarray:
        """(4, 4) float64, world frame -> colour-camera frame (inverse of cam2world)."""
        return np.linalg.inv(self.cam2world)

    @property
    def center_world(self) -> np.ndarray:
        """(3,) float64, the camera centre in the world frame, metres."""
        return self.cam2world[:3, 3].copy()

    def _rt(self, dtype, device):
        key = (dtype, str(device))
        if key not in self._cache:
            w2c = self.world2cam
            self._cache[key] = (torch.as_tensor(w2c[:3, :3], dtype=dtype, device=device),
                                torch.as_tensor(w2c[:3, 3], dtype=dtype, device=device))
        return self._cache[key]

    # -- torch (differentiable) ------------------------------------------------------------
    def to_cam(self, points_world: torch.Tensor) -> torch.Tensor:
        """(..., 3) world frame -> (..., 3) colour-camera frame, metres; differentiable."""
        R, t = self._rt(points_world.dtype, points_world.device)
        return points_world @ R.T + t

    def project_cam(self, points_cam: torch.Tensor, min_z: float = 1e-3) -> torch.Tensor:
        """(..., 3) colour-camera frame -> (..., 2) pixels (u = column, v = row). Depths are
        clamped to ``min_z`` metres so points behind the camera give finite values."""
        z = points_cam[..., 2].clamp_min(min_z)
        u = self.fx * points_cam[..., 0] / z + self.cx
        v = self.fy * points_cam[..., 1] / z + self.cy
        return torch.stack([u, v], dim=-1)

    def project(self, points_world: torch.Tensor) -> torch.Tensor:
        """(..., 3) world frame, metres -> (..., 2) colour pixels; differentiable."""
        return self.project_cam(self.to_cam(points_world))

    # -- numpy ---------------------------------------------------------------------------------
    def to_cam_np(self, points_world) -> np.ndarray:
        """(N, 3) world -> (N, 3) float64 colour-camera frame."""
        w2c = self.world2cam
        return np.asarray(points_world, np.float64).reshape(-1, 3) @ w2c[:3, :3].T + w2c[:3, 3]

    def to_world_np(self, points_cam) -> np.ndarray:
        """(N, 3) colour-camera frame -> (N, 3) float64 world frame."""
        c2w = self.cam2world
        return np.asarray(points_cam, np.float64).reshape(-1, 3) @ c2w[:3, :3].T + c2w[:3, 3]

    def project_cam_np(self, points_cam) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) colour-camera frame -> ((N, 2) float64 pixels, (N,) float64 depth z)."""
        p = np.asarray(points_cam, np.float64).reshape(-1, 3)
        z = p[:, 2]
        zs = np.where(z > 1e-6, z, 1e-6)
        return np.stack([self.fx * p[:, 0] / zs + self.cx, self.fy * p[:, 1] / zs + self.cy], 1), z

    def pixel_rays_cam(self, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Rays through pixel centres on a ``stride`` grid: ((H', W', 2) pixels (u, v), (H', W', 3)
        unit directions, colour-camera frame)."""
        us = np.arange(stride / 2.0, self.width, stride)
        vs = np.arange(stride / 2.0, self.height, stride)
        u, v = np.meshgrid(us, vs)
        d = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], -1)
        return np.stack([u, v], -1), d / np.linalg.norm(d, axis=-1, keepdims=True)
