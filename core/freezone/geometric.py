"""The free zone: where the body may be, as points plus a precomputed distance field.

``FreeZone`` holds the free-zone points (M, 3) (world frame, metres) and a ``DenseGrid`` of the
unsigned distance to the nearest of them, computed ONCE per stage (a distance transform) and
read per evaluation by trilinear lookup (O(N), no N x M chamfer). The FZ term robustifies that
distance for the body's internal points (docs/method.md, section C).

A provider implements ``compute(centre_world, frame, prep, current_vertices) -> FreeZone``.
``GeometricFreeZone`` (here) derives the zone from geometry alone; the learned network of
``docs/method.md`` (FZNet, ``provider = "fznet"``) plugs into the same protocol.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

from ..geometry.grid import DenseGrid, grid_points
from ..geometry.nearest import mask_distance_field, nodes_within


@dataclass(eq=False)
class FreeZone:
    """points: (M, 3) float32 world frame, metres (M may be 0). field: DenseGrid of the distance
    to the nearest point (metres), or None when there are no points. info: counts and timings."""

    points: np.ndarray
    field: DenseGrid | None
    # dataclasses.field spelled out: the attribute ``field`` above shadows the bare name here
    info: dict = dataclasses.field(default_factory=dict)

    def distance(self, points_world: torch.Tensor) -> torch.Tensor:
        """(..., 3) torch world points -> (...) distance to the free zone (0 inside), trilinear,
        differentiable. Zero everywhere when the zone is empty (the term then switches off)."""
        if self.field is None:
            return points_world[..., 0] * 0.0
        return self.field.lookup(points_world)


class FreeZoneProvider(Protocol):
    """Anything that turns a frame into a free zone around ``centre_world`` (3,)."""

    def compute(self, centre_world, frame, prep, current_vertices) -> FreeZone:  # pragma: no cover
        ...


def observed_points_cam(frame, prep, max_points: int = 200_000) -> np.ndarray:
    """(N, 3) float64 colour-camera points of every surface the depth camera saw: the body scan
    plus, when the full depth image and the calibration are at hand, the whole depth image."""
    pts = [np.asarray(frame.scan_cam, np.float64).reshape(-1, 3)]
    depth = getattr(frame, "depth_m", None)
    if prep.calibration is not None and depth is not None and np.any(depth > 0):
        from ..data.depth import common_to_color_cam, unproject_pixels_to_common

        flat = np.asarray(depth, np.float64).reshape(-1)
        idx = np.flatnonzero(np.isfinite(flat) & (flat > 0))
        if len(idx) > max_points:
            idx = idx[:: int(np.ceil(len(idx) / max_points))]
        v, u = np.divmod(idx, depth.shape[1])
        common = unproject_pixels_to_common(u, v, flat[idx], prep.calibration.ir, image_shape=depth.shape)
        pts.append(common_to_color_cam(common, prep.calibration))
    p = np.concatenate(pts)
    return p[np.isfinite(p).all(1) & (p[:, 2] > 0.01)]


def depth_map(points_cam: np.ndarray, camera, stride: int, fill_holes: bool = True) -> np.ndarray:
    """Z-buffer of ``points_cam`` (N, 3) on the colour image in ``stride``-pixel cells:
    (H / stride, W / stride) float64 metres, the nearest observed depth per cell, inf where none.
    ``fill_holes``: an empty cell takes the nearest depth of its 3 x 3 neighbourhood (closes the
    gaps a sparse depth image leaves between its samples; grows the observed area by one cell)."""
    h, w = int(np.ceil(camera.height / stride)), int(np.ceil(camera.width / stride))
    zbuf = np.full(h * w, np.inf)
    if len(points_cam):
        uv, z = camera.project_cam_np(points_cam)
        c = np.floor(uv / stride).astype(np.int64)
        ok = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h) & (z > 0)
        np.minimum.at(zbuf, c[ok, 1] * w + c[ok, 0], z[ok])
    zbuf = zbuf.reshape(h, w)
    if fill_holes:
        from scipy.ndimage import minimum_filter

        holes = ~np.isfinite(zbuf)
        zbuf[holes] = minimum_filter(zbuf, size=3, mode="nearest")[holes]
    return zbuf


@dataclass
class GeometricFreeZone:
    """A free zone from geometry alone (no learning).

    A ``dim``^3 grid on a cube of side ``size`` metres around the centre (the current root);
    a node is free when it is
    * outside the scene: scene SDF > ``sdf_margin`` metres;
    * above the floor: z > floor + ``floor_margin`` (the reference uses 0.1 m; lower keeps the
      feet of people standing or sitting with their feet on the floor inside the zone);
    * not seen empty: its depth in the colour camera is not in front of the observed surface
      of its image cell (``stride`` pixels) by more than ``carve_margin`` metres (observed
      surfaces: the body scan, plus the full depth image when available);
    * within reach: within ``reach`` metres of the current fit's vertices or of the scan.
    """

    dim: int = 64
    size: float = 2.0
    sdf_margin: float = 0.02
    floor_margin: float = 0.03
    carve_margin: float = 0.05
    stride: int = 8
    reach: float = 0.4

    def compute(self, centre_world, frame, prep, current_vertices) -> FreeZone:
        """The zone on the grid around ``centre_world`` (3,) world frame. The four tests are
        independent per node, so they run cheapest and most selective first (floor, camera,
        reach) and the scene SDF is read only at the nodes still free (a sixth of the grid)."""
        import time

        t0 = time.perf_counter()
        c = np.asarray(centre_world, np.float64).reshape(3)
        lo, hi = c - self.size / 2.0, c + self.size / 2.0
        nodes = grid_points(lo, hi, self.dim)
        free = nodes[:, 2] > prep.floor_z + self.floor_margin
        info: dict[str, float] = {"after_floor": int(free.sum())}
        # carve the space the depth camera sees as empty
        zbuf = _frame_depth_map(frame, prep, self.stride)
        idx = np.flatnonzero(free)
        uv, z = prep.camera.project_cam_np(prep.camera.to_cam_np(nodes[idx]))
        cell = np.floor(uv / self.stride).astype(np.int64)
        h, w = zbuf.shape
        inside = (cell[:, 0] >= 0) & (cell[:, 0] < w) & (cell[:, 1] >= 0) & (cell[:, 1] < h) & (z > 0)
        seen = np.full(len(idx), np.inf)
        seen[inside] = zbuf[cell[inside, 1], cell[inside, 0]]
        empty = np.isfinite(seen) & (z < seen - self.carve_margin)  # unobserved cells: unknown
        free[idx[empty]] = False
        info["after_carve"] = int(free.sum())
        # within reach of the body
        anchors = [np.asarray(frame.scan_world, np.float64).reshape(-1, 3)]
        if current_vertices is not None:
            cv = current_vertices.detach().cpu().numpy() if hasattr(current_vertices, "detach") else current_vertices
            anchors.append(np.asarray(cv, np.float64).reshape(-1, 3))
        anchors = np.concatenate(anchors)
        idx = np.flatnonzero(free)
        if len(anchors) and len(idx):
            free[idx[~nodes_within(anchors, lo, hi, self.dim, idx, self.reach)]] = False
        info["after_reach"] = int(free.sum())
        # outside the scene
        idx = np.flatnonzero(free)
        if len(idx):
            free[idx[prep.sdf_np(nodes[idx]) <= self.sdf_margin]] = False
        points = nodes[free].astype(np.float32)
        info["points"] = int(len(points))
        fld = mask_distance_field(free.reshape((self.dim,) * 3), lo, hi) if len(points) else None
        info["seconds"] = time.perf_counter() - t0
        return FreeZone(points=points, field=fld, info=info)


def _frame_depth_map(frame, prep, stride: int) -> np.ndarray:
    """``depth_map`` of everything the frame's depth camera saw, kept on the frame (every stage
    of a fit asks for it again)."""
    cache = getattr(frame, "_fz_depth_maps", None)
    if cache is None:
        cache = {}
        try:
            object.__setattr__(frame, "_fz_depth_maps", cache)
        except (AttributeError, TypeError):  # a frame type that takes no attributes: no cache
            pass
    key = (id(prep.camera), int(stride))
    if key not in cache:
        cache[key] = depth_map(observed_points_cam(frame, prep), prep.camera, stride)
    return cache[key]
