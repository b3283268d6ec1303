"""Nearest-neighbour queries that stay differentiable, and unsigned distance fields on grids.

The pattern everywhere: find the nearest target with a k-d tree (scipy ``cKDTree``) on detached
float64 data, then recompute the distance in torch from the gathered target, so gradients flow to
the queries (and to the targets when they are a moving tensor). The index is piecewise constant,
so this is the exact gradient of the nearest distance almost everywhere.

Frames: any, as long as queries and targets share it; metres.
"""
from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..errors import ParameterError
from .grid import DenseGrid, grid_points

WORKERS = -1   # cKDTree query threads (-1: all cores)


def _np_points(x, name: str) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ParameterError(f"{name} must be (N, 3), got {a.shape}")
    return a


def _distance(x: torch.Tensor, y: torch.Tensor, squared: bool) -> torch.Tensor:
    sq = ((x - y) ** 2).sum(-1)
    if squared:
        return sq
    # sqrt with a zero (sub)gradient where the distance is exactly 0 (no NaN)
    return torch.linalg.vector_norm(x - y, dim=-1)


class NearestIndex:
    """A k-d tree over fixed target points.

    points: (M, 3) numpy (or torch, detached), M >= 1.
    """

    def __init__(self, points):
        self.points = _np_points(points, "NearestIndex points")
        if len(self.points) == 0:
            raise ParameterError("NearestIndex needs at least one point")
        self.tree = cKDTree(self.points)
        self._torch_cache = {}

    def _targets(self, dtype, device) -> torch.Tensor:
        key = (dtype, str(device))
        t = self._torch_cache.get(key)
        if t is None:
            t = torch.as_tensor(self.points).to(dtype=dtype, device=device)
            self._torch_cache[key] = t
        return t

    def query_index(self, x) -> np.ndarray:
        """(N,) int64 index of the nearest target of each query ``x`` (N, 3)."""
        return self.tree.query(_np_points(x, "query points"), k=1, workers=WORKERS)[1]

    def query(self, x: torch.Tensor, squared: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Nearest target of each query point.

        x: (N, 3) torch (float32/64), same frame as the targets.
        Returns (dist (N,) torch in x's dtype, differentiable w.r.t. x -- squared distance when
        ``squared``; idx (N,) int64 torch).
        """
        if not isinstance(x, torch.Tensor):
            x = torch.as_tensor(np.asarray(x, dtype=np.float64))
        idx = torch.as_tensor(self.query_index(x), device=x.device)
        y = self._targets(x.dtype, x.device)[idx]
        return _distance(x, y, squared), idx


def nearest_distance(x: torch.Tensor, y: torch.Tensor, squared: bool = False,
                     return_index: bool = False):
    """Distance from each of ``x`` (N, 3) to its nearest point of ``y`` (M, 3), both torch.

    Builds a cKDTree on ``y.detach()`` every call (O(M log M + N log M)) and recomputes the
    distance in torch, so it is differentiable w.r.t. both ``x`` and ``y``.
    Returns (N,) distances (squared when ``squared``), plus the (N,) int64 indices into ``y`` when
    ``return_index``.
    """
    if y.shape[0] == 0:
        raise ParameterError("nearest_distance: the target set y is empty")
    idx_np = cKDTree(_np_points(y, "y")).query(_np_points(x, "x"), k=1, workers=WORKERS)[1]
    idx = torch.as_tensor(idx_np, device=x.device)
    d = _distance(x, y[idx].to(x.dtype), squared)
    return (d, idx) if return_index else d


def distance_field(points, grid_min, grid_max, dim: int,
                   truncate: float | None = None) -> DenseGrid:
    """Unsigned distance to the nearest of ``points`` (M, 3) at the nodes of a ``dim``^3 grid on
    [grid_min, grid_max] (see ``grid``), metres; read it back with ``trilinear`` / ``lookup``.

    truncate: if given, distances beyond it are stored as ``truncate`` (faster queries).
    The trilinear reading of it is within ``spacing * sqrt(3) / 2`` of the true distance
    (the distance function is 1-Lipschitz).
    """
    p = _np_points(points, "distance_field points")
    if len(p) == 0:
        raise ParameterError("distance_field: no points")
    nodes = grid_points(grid_min, grid_max, dim)
    ub = np.inf if truncate is None else float(truncate)
    d = cKDTree(p).query(nodes, k=1, workers=WORKERS, distance_upper_bound=ub)[0]
    if truncate is not None:
        d = np.minimum(d, ub)
    return DenseGrid(d.reshape(dim, dim, dim).astype(np.float32), grid_min, grid_max)


def mask_distance_field(mask: np.ndarray, grid_min, grid_max) -> DenseGrid:
    """Euclidean distance from every node of a grid to the nearest node where ``mask`` is True,
    metres (0 on the mask): the exact ``distance_field`` of the mask's node positions, computed
    by a distance transform in O(nodes) instead of a k-d query per node (64^3: ~0.03 s vs ~0.5 s).

    mask: (D, D, D) bool, indexed [x, y, z] as ``grid_points``; at least one True.
    """
    from scipy.ndimage import distance_transform_edt

    m = np.asarray(mask, bool)
    if m.ndim != 3 or len(set(m.shape)) != 1:
        raise ParameterError(f"mask_distance_field needs a (D, D, D) mask, got {m.shape}")
    if not m.any():
        raise ParameterError("mask_distance_field: the mask is empty")
    lo = np.asarray(grid_min, np.float64).reshape(3)
    hi = np.asarray(grid_max, np.float64).reshape(3)
    spacing = (hi - lo) / (m.shape[0] - 1)
    d = distance_transform_edt(~m, sampling=spacing)
    return DenseGrid(d.astype(np.float32), lo, hi)


def nodes_within(points, grid_min, grid_max, dim: int, node_index: np.ndarray, radius: float) -> np.ndarray:
    """(K,) bool: which of the grid nodes ``node_index`` (K,) (flat, C order of ``grid_points``)
    lie within ``radius`` metres of any of ``points`` (M, 3) -- the same answer as a k-d query
    per node, for a fraction of its cost.

    The points are snapped to their nearest nodes and a distance transform gives every node's
    distance ``e`` to the snapped set; snapping moves a point by at most ``r`` = half a cell
    diagonal, so the true distance is within ``e +- r``. Only the nodes in the shell
    ``radius - r < e <= radius + r`` need the exact query. Points outside the grid's box cannot
    be snapped: they get the exact query for every node the transform leaves out.
    """
    from scipy.ndimage import distance_transform_edt

    idx = np.asarray(node_index, np.int64).reshape(-1)
    p = _np_points(points, "nodes_within points")
    out = np.zeros(len(idx), bool)
    if len(p) == 0 or len(idx) == 0:
        return out
    lo = np.asarray(grid_min, np.float64).reshape(3)
    hi = np.asarray(grid_max, np.float64).reshape(3)
    dim = int(dim)
    h = (hi - lo) / (dim - 1)
    # the positions of the asked nodes only (the same numbers as ``grid_points(...)[idx]``)
    ijk = np.unravel_index(idx, (dim,) * 3)
    nodes = np.stack([np.linspace(lo[a], hi[a], dim)[ijk[a]] for a in range(3)], axis=-1)
    inside = np.all((p >= lo) & (p <= hi), axis=1)
    pin, pout = p[inside], p[~inside]
    undecided = np.ones(len(idx), bool)
    if len(pin):
        cell = np.clip(np.rint((pin - lo) / h).astype(np.int64), 0, dim - 1)
        mask = np.ones((dim,) * 3, bool)
        mask[cell[:, 0], cell[:, 1], cell[:, 2]] = False
        e = distance_transform_edt(mask, sampling=h).reshape(-1)[idx]
        r = 0.5 * float(np.linalg.norm(h))
        out = e <= radius - r
        undecided = ~out & (e <= radius + r)
        shell = np.flatnonzero(undecided)
        if len(shell):
            d = cKDTree(pin).query(nodes[shell], k=1, distance_upper_bound=radius, workers=1)[0]
            out[shell] = np.isfinite(d)
        undecided = ~out
    if len(pout) and undecided.any():
        rest = np.flatnonzero(undecided)
        d = cKDTree(pout).query(nodes[rest], k=1, distance_upper_bound=radius, workers=1)[0]
        out[rest] = np.isfinite(d)
    return out
