"""Dense regular 3D grids (signed / unsigned distance fields) and their trilinear lookup.

Convention (the PROX SDF one): a grid of ``D`` nodes per axis spans the axis-aligned box
``[grid_min, grid_max]`` (world frame, metres), node ``(i, j, k)`` sits at

    grid_min + (grid_max - grid_min) * (i, j, k) / (D - 1)

and ``values[i, j, k]`` is the field there (``values`` indexed ``[x, y, z]``). This is
``torch.nn.functional.grid_sample`` with ``align_corners=True``; PROX stores the array flat in
C order of ``[x, y, z]``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ..errors import ParameterError


class GridGeometry:
    """Where the nodes of a grid are, for any class with ``values`` (D, D, D, ...) and ``grid_min``
    / ``grid_max`` (3,) world frame, metres (see the module docstring)."""

    # declared for the type checker only (this class is no dataclass, so these are no fields);
    # the subclasses define and fill them
    values: np.ndarray
    grid_min: np.ndarray
    grid_max: np.ndarray

    @property
    def dim(self) -> int:
        """Number of nodes per axis, D."""
        return int(self.values.shape[0])

    @property
    def spacing(self) -> np.ndarray:
        """(3,) metres between neighbouring nodes along x, y, z."""
        return (self.grid_max - self.grid_min) / (self.dim - 1)

    def points(self) -> np.ndarray:
        """(D^3, 3) float64 world positions of the nodes, in the C order of ``values``."""
        return grid_points(self.grid_min, self.grid_max, self.dim)


@dataclass(eq=False)
class DenseGrid(GridGeometry):
    """A scalar field sampled on a regular grid.

    values:   (D, D, D) float32, indexed [x, y, z] (the unit is the field's, metres for distances).
    grid_min: (3,) float64, world frame, metres: position of node (0, 0, 0).
    grid_max: (3,) float64, world frame, metres: position of node (D-1, D-1, D-1).
    """

    values: np.ndarray = field(repr=False)
    grid_min: np.ndarray
    grid_max: np.ndarray

    def __post_init__(self):
        self.values = np.ascontiguousarray(self.values, dtype=np.float32)
        self.grid_min = np.asarray(self.grid_min, dtype=np.float64).reshape(-1)
        self.grid_max = np.asarray(self.grid_max, dtype=np.float64).reshape(-1)
        v = self.values
        if v.ndim != 3 or not (v.shape[0] == v.shape[1] == v.shape[2]) or v.shape[0] < 2:
            raise ParameterError(f"DenseGrid values must be (D, D, D) with D >= 2, got {v.shape}")
        if self.grid_min.shape != (3,) or self.grid_max.shape != (3,):
            raise ParameterError(
                f"DenseGrid grid_min / grid_max must be (3,), got {self.grid_min.shape} / "
                f"{self.grid_max.shape}")
        if not np.all(self.grid_max > self.grid_min):
            raise ParameterError(
                f"DenseGrid needs grid_max > grid_min on every axis, got min {self.grid_min} "
                f"max {self.grid_max}")
        self._torch_cache = {}

    def torch_values(self, dtype=torch.float32, device=None) -> torch.Tensor:
        """``values`` as a (D, D, D) torch tensor (cached per dtype / device; do not modify)."""
        key = (dtype, str(device))
        t = self._torch_cache.get(key)
        if t is None:
            t = torch.as_tensor(self.values).to(dtype=dtype, device=device)
            self._torch_cache[key] = t
        return t

    def lookup(self, points: torch.Tensor) -> torch.Tensor:
        """Trilinear lookup at ``points`` (..., 3) torch (world frame, metres) -> (...), in the
        dtype of ``points``, differentiable w.r.t. ``points``; clamped to the border outside."""
        vals = self.torch_values(points.dtype if points.is_floating_point() else torch.float32,
                                 points.device)
        return trilinear(vals, self.grid_min, self.grid_max, points)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Numpy lookup: ``points`` (..., 3) world frame, metres -> (...) float64."""
        p = torch.as_tensor(np.asarray(points, dtype=np.float64))
        with torch.no_grad():
            return self.lookup(p).numpy()


def grid_points(grid_min, grid_max, dim: int) -> np.ndarray:
    """(dim^3, 3) float64 node positions of a grid (see module docstring), C order of [x, y, z]."""
    lo = np.asarray(grid_min, dtype=np.float64).reshape(3)
    hi = np.asarray(grid_max, dtype=np.float64).reshape(3)
    if int(dim) < 2:
        raise ParameterError(f"grid dim must be >= 2, got {dim}")
    axes = [np.linspace(lo[a], hi[a], int(dim)) for a in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def trilinear(grid_values: torch.Tensor, grid_min, grid_max, points: torch.Tensor) -> torch.Tensor:
    """Trilinear interpolation of a dense grid at arbitrary points, O(N).

    grid_values: (D, D, D) torch, indexed [x, y, z] (module convention).
    grid_min, grid_max: (3,) array-likes or tensors, world frame, metres.
    points: (N, 3) or (B, N, 3) (any leading shape ``...``) torch, world frame, metres.
    Returns (...) values in the dtype of ``points`` (the grid is cast to it).

    Border padding: coordinates outside the box are clamped to it (the value of the nearest
    border point, zero gradient along the clamped axis) -- ``grid_sample(padding_mode="border",
    align_corners=True)``, which does the work (float32 and float64; one kernel, about 40 % faster
    forward and backward than gathering the 8 corners in Python for a few thousand points).
    Differentiable w.r.t. ``points`` (and ``grid_values``).
    """
    import torch.nn.functional as F

    if points.shape[-1] != 3:
        raise ParameterError(f"trilinear: points must be (..., 3), got {tuple(points.shape)}")
    if grid_values.dim() != 3:
        raise ParameterError(
            f"trilinear: grid_values must be (D, D, D), got {tuple(grid_values.shape)}")
    dtype = points.dtype if points.is_floating_point() else torch.float32
    device = points.device
    vals = grid_values.to(dtype=dtype, device=device)
    lo = torch.as_tensor(grid_min, dtype=dtype, device=device).reshape(3)
    hi = torch.as_tensor(grid_max, dtype=dtype, device=device).reshape(3)

    lead = points.shape[:-1]
    p = points.reshape(-1, 3).to(dtype)
    # grid_sample's input is (N, C, D, H, W) with the grid's last axis ordered (W, H, D): our
    # values are [x, y, z], so x is its D, and the coordinates go in as (z, y, x) in [-1, 1]
    g = ((p - lo) / (hi - lo) * 2.0 - 1.0).flip(-1).reshape(1, 1, 1, -1, 3)
    out = F.grid_sample(vals[None, None], g, mode="bilinear", padding_mode="border", align_corners=True)
    return out.reshape(lead)
