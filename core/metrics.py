"""Evaluation metrics (docs/method.md, section E). All inputs are numpy arrays in the world (scene)
frame, metres.

* ``jpe`` / ``v2v``: mean Euclidean joint / vertex error, mm.
* ``pa_jpe`` / ``pa_v2v``: the same after similarity Procrustes alignment of the prediction onto the
  ground truth (scale, rotation, translation, per frame), mm.
* ``pm``: mean over scan points of the distance to the closest vertex of the fitted mesh, **mm**
  (the paper's PM column is the reference code's mean *squared* distance in units of 1e-3 m^2:
  ``pm_sq`` gives that figure, so "4.10" in the paper is ``pm_sq == 4.10``).
* ``nc``: fraction (0..1, not percent) of body vertices with non-negative scene SDF;
  ``vnc``: the same over internal (volume) points.
* ``visible_ratio``: fraction of ground-truth body vertices within 2 cm of a scan point (our
  definition; the reference ships none).
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from .errors import ParameterError
from .geometry.grid import DenseGrid
from .geometry.procrustes import similarity_procrustes


def _pair(pred, gt, name: str) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    if p.shape != g.shape or p.ndim not in (2, 3) or p.shape[-1] != 3 or p.shape[-2] == 0:
        raise ParameterError(f"{name}: prediction and ground truth must both be (N, 3) or "
                             f"(B, N, 3) with N >= 1, got {p.shape}, {g.shape}")
    return p, g


def _points(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ParameterError(f"{name} must be (N, 3), got {a.shape}")
    return a


def _mean_error_mm(p, g) -> float:
    return float(np.linalg.norm(p - g, axis=-1).mean() * 1000.0)


def _aligned(p, g) -> np.ndarray:
    if p.ndim == 2:
        return similarity_procrustes(p, g)[3]
    return np.stack([similarity_procrustes(pi, gi)[3] for pi, gi in zip(p, g)])


def jpe(pred_joints, gt_joints) -> float:
    """Mean joint position error, mm. (J, 3) or (B, J, 3) (mean over frames and joints)."""
    p, g = _pair(pred_joints, gt_joints, "jpe")
    return _mean_error_mm(p, g)


def v2v(pred_verts, gt_verts) -> float:
    """Mean vertex-to-vertex error, mm (same topology). (V, 3) or (B, V, 3)."""
    p, g = _pair(pred_verts, gt_verts, "v2v")
    return _mean_error_mm(p, g)


def pa_jpe(pred_joints, gt_joints) -> float:
    """JPE after per-frame similarity Procrustes of the prediction onto the ground truth, mm."""
    p, g = _pair(pred_joints, gt_joints, "pa_jpe")
    return _mean_error_mm(_aligned(p, g), g)


def pa_v2v(pred_verts, gt_verts) -> float:
    """V2V after per-frame similarity Procrustes of the prediction onto the ground truth, mm."""
    p, g = _pair(pred_verts, gt_verts, "pa_v2v")
    return _mean_error_mm(_aligned(p, g), g)


def _scan_to_mesh_sq(scan_points, fitted_vertices, fitted_faces=None) -> np.ndarray:
    s = _points(scan_points, "pm scan_points")
    v = _points(fitted_vertices, "pm fitted_vertices")
    if len(s) == 0 or len(v) == 0:
        raise ParameterError(f"pm: needs scan points and vertices, got {len(s)} and {len(v)}")
    if fitted_faces is None:
        d = cKDTree(v).query(s, k=1, workers=-1)[0]
        return d ** 2
    import igl

    from .geometry.sdf import as_mesh_arrays

    vv, ff = as_mesh_arrays(v, fitted_faces)
    return igl.point_mesh_squared_distance(np.ascontiguousarray(s), vv, ff)[0]


def pm(scan_points, fitted_vertices, fitted_faces=None) -> float:
    """Point-to-mesh error, mm: mean over ``scan_points`` (N, 3) of the distance to the closest
    vertex of the fitted mesh ``fitted_vertices`` (V, 3) -- the reference's definition. With
    ``fitted_faces`` (F, 3) the closest point on the triangles is used instead (never larger).
    See ``pm_sq`` for the paper's squared figure."""
    return float(np.sqrt(_scan_to_mesh_sq(scan_points, fitted_vertices, fitted_faces)).mean()
                 * 1000.0)


def pm_sq(scan_points, fitted_vertices, fitted_faces=None) -> float:
    """The reference's PM figure: mean squared scan-to-closest-vertex distance in 1e-3 m^2."""
    return float(_scan_to_mesh_sq(scan_points, fitted_vertices, fitted_faces).mean() * 1000.0)


SdfLike = Callable[[np.ndarray], np.ndarray] | DenseGrid


def _sdf_values(points, sdf_fn: SdfLike) -> np.ndarray:
    p = _points(points, "points")
    if len(p) == 0:
        raise ParameterError("non-collision metric: no points")
    if not (isinstance(sdf_fn, DenseGrid) or callable(sdf_fn)):
        raise ParameterError(f"sdf_fn must be a DenseGrid or a callable (N, 3) -> (N,), "
                             f"got {type(sdf_fn).__name__}")
    vals = np.asarray(sdf_fn(p), dtype=np.float64).reshape(-1)
    if len(vals) != len(p):
        raise ParameterError(f"sdf_fn returned {len(vals)} values for {len(p)} points")
    return vals


def nc(vertices, sdf_fn: SdfLike) -> float:
    """Non-collision: fraction (0..1) of ``vertices`` (V, 3) whose scene SDF is >= 0.
    ``sdf_fn``: a DenseGrid (trilinear, border-clamped) or a callable (N, 3) -> (N,) metres."""
    return float((_sdf_values(vertices, sdf_fn) >= 0).mean())


def vnc(internal_points, sdf_fn: SdfLike) -> float:
    """Volume non-collision: ``nc`` over the body's internal (volume) points (P, 3)."""
    return float((_sdf_values(internal_points, sdf_fn) >= 0).mean())


def visible_ratio(gt_vertices, scan_points, radius: float = 0.02) -> float:
    """Fraction (0..1) of body vertices ``gt_vertices`` (V, 3) within ``radius`` metres of a scan
    point ``scan_points`` (N, 3): how much of the body the scan covers (0 for an empty scan)."""
    v = _points(gt_vertices, "visible_ratio gt_vertices")
    s = _points(scan_points, "visible_ratio scan_points")
    if len(s) == 0:
        return 0.0
    d = cKDTree(s).query(v, k=1, workers=-1, distance_upper_bound=radius)[0]
    return float((d <= radius).mean())


def frame_metrics(pred_vertices=None, pred_joints=None, gt_vertices=None, gt_joints=None,
                  scan_points=None, faces=None, sdf=None, internal_points=None) -> dict:
    """Every metric the given inputs allow, as a dict of floats (world frame inputs, metres):

    jpe, pa_jpe (mm)       if pred_joints and gt_joints;
    v2v, pa_v2v (mm)       if pred_vertices and gt_vertices;
    pm (mm), pm_sq (1e-3 m^2)  if scan_points and pred_vertices (closest vertex, the reference's);
    pm_surface (mm)        also, if faces (F, 3): closest point on the fitted triangles;
    nc (0..1)              if pred_vertices and sdf (DenseGrid or callable);
    vnc (0..1)             if internal_points and sdf;
    visible_ratio (0..1)   if gt_vertices and scan_points.
    """
    out: dict[str, float] = {}
    if pred_joints is not None and gt_joints is not None:
        out["jpe"] = jpe(pred_joints, gt_joints)
        out["pa_jpe"] = pa_jpe(pred_joints, gt_joints)
    if pred_vertices is not None and gt_vertices is not None:
        out["v2v"] = v2v(pred_vertices, gt_vertices)
        out["pa_v2v"] = pa_v2v(pred_vertices, gt_vertices)
    if scan_points is not None and pred_vertices is not None and len(scan_points):
        sq = _scan_to_mesh_sq(scan_points, pred_vertices)
        out["pm"] = float(np.sqrt(sq).mean() * 1000.0)
        out["pm_sq"] = float(sq.mean() * 1000.0)
        if faces is not None:
            out["pm_surface"] = pm(scan_points, pred_vertices, faces)
    if sdf is not None and pred_vertices is not None:
        out["nc"] = nc(pred_vertices, sdf)
    if sdf is not None and internal_points is not None:
        out["vnc"] = vnc(internal_points, sdf)
    if gt_vertices is not None and scan_points is not None:
        out["visible_ratio"] = visible_ratio(gt_vertices, scan_points)
    return out
