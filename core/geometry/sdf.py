"""Signed distance field of a scene mesh on a dense grid, PROX's file format, an on-disk cache and a
mesh sanity check.

The sign convention is PROX's: negative inside the scene geometry (inside furniture, behind walls),
positive in free space. Scanned scene meshes are rarely watertight, so the sign comes from the
(fast) generalised winding number by default, which degrades gracefully on holes; pseudo-normal
signs flip across holes and overlapping parts.

Distances use libigl (``igl.signed_distance``, AABB tree, C++), a 128^3 grid of a 50k-face mesh
takes seconds (see ``benchmarks/bench_geometry.py``).
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from ..errors import InputFileError, ParameterError
from .grid import DenseGrid, grid_points

SIGN_TYPES = ("fast_winding_number", "winding_number", "pseudonormal", "unsigned")
_CHUNK = 1 << 19


def as_mesh_arrays(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """Validate and convert a triangle mesh: -> (V, 3) float64, (F, 3) int64 (C-contiguous).

    Raises ParameterError on wrong shapes, non-finite vertices or out-of-range face indices.
    """
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64))
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ParameterError(f"mesh vertices must be (V, 3), got {v.shape}")
    if f.size == 0:
        f = f.reshape(0, 3)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ParameterError(f"mesh faces must be (F, 3) triangles, got {f.shape}")
    if f.size and not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.equal(np.mod(f, 1), 0)):
            raise ParameterError("mesh faces must hold integer vertex indices")
    f = np.ascontiguousarray(f, dtype=np.int64)
    if not np.all(np.isfinite(v)):
        raise ParameterError(f"mesh vertices contain {int((~np.isfinite(v)).any(1).sum())} "
                             "non-finite rows")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ParameterError(
            f"mesh face indices must lie in [0, {len(v) - 1}], got [{f.min()}, {f.max()}]")
    return v, f


def _sign_enum(sign: str):
    import igl

    if sign not in SIGN_TYPES:
        raise ParameterError(f"sign must be one of {SIGN_TYPES}, got {sign!r}")
    return getattr(igl, "SIGNED_DISTANCE_TYPE_" + sign.upper())


def signed_distance(points, vertices, faces, sign: str = "fast_winding_number") -> np.ndarray:
    """Signed distance from ``points`` (N, 3) to a triangle mesh (same frame, metres) -> (N,)
    float64, negative inside. ``sign``: one of SIGN_TYPES ("unsigned" gives |d|). Chunked, libigl."""
    import igl

    v, f = as_mesh_arrays(vertices, faces)
    if len(f) == 0:
        raise ParameterError("signed_distance: the mesh has no faces")
    p = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    st = _sign_enum(sign)
    out = np.empty(len(p), dtype=np.float64)
    for s in range(0, len(p), _CHUNK):
        q = p[s:s + _CHUNK]
        if sign == "fast_winding_number":
            # libigl 2.6.3's own FAST_WINDING_NUMBER mode returns inexact magnitudes (up to 6 mm
            # off on a unit-size sphere, tens of cm where parts overlap): take the exact unsigned
            # distance and the sign of the fast winding number (inside where w > 1/2) separately.
            d = igl.signed_distance(q, v, f, igl.SIGNED_DISTANCE_TYPE_UNSIGNED)[0]
            w = igl.fast_winding_number(v, f, q)
            out[s:s + _CHUNK] = np.where(w > 0.5, -np.abs(d), np.abs(d))
        else:
            out[s:s + _CHUNK] = igl.signed_distance(q, v, f, st)[0]
    return out


def scene_bounds(vertices, padding: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds of ``vertices`` (V, 3) grown by ``padding`` metres on every side."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    if len(v) == 0:
        raise ParameterError("scene_bounds: no vertices")
    return v.min(0) - float(padding), v.max(0) + float(padding)


def compute_scene_sdf(vertices, faces, dim: int = 128, padding: float = 0.1,
                      sign: str = "fast_winding_number", bounds=None) -> DenseGrid:
    """Signed distance field of a scene mesh on a ``dim``^3 grid.

    vertices (V, 3), faces (F, 3): the scene mesh, world frame, metres.
    dim: nodes per axis. padding: metres added on each side of the mesh bounds (ignored when
    ``bounds=(grid_min, grid_max)`` is given). sign: see SIGN_TYPES.
    Returns a DenseGrid of float32 signed distances in metres, negative inside.
    """
    v, f = as_mesh_arrays(vertices, faces)
    if len(f) == 0:
        raise ParameterError("compute_scene_sdf: the scene mesh has no faces")
    if int(dim) < 2:
        raise ParameterError(f"compute_scene_sdf: dim must be >= 2, got {dim}")
    lo, hi = scene_bounds(v, padding) if bounds is None else (
        np.asarray(bounds[0], np.float64), np.asarray(bounds[1], np.float64))
    d = signed_distance(grid_points(lo, hi, dim), v, f, sign)
    return DenseGrid(d.reshape(dim, dim, dim).astype(np.float32), lo, hi)


def load_prox_sdf(npy_path, json_path) -> DenseGrid:
    """Load a PROX scene SDF: ``<scene>_sdf.npy`` (flat float dim^3, C order of [x, y, z]) and
    ``<scene>.json`` ({"min": [3], "max": [3], "dim": D}, world frame, metres)."""
    npy_path, json_path = Path(npy_path), Path(json_path)
    try:
        with open(json_path, "r", encoding="utf-8") as fh:
            meta = json.load(fh)
    except FileNotFoundError:
        raise InputFileError(json_path, "SDF description file not found") from None
    except (OSError, ValueError) as exc:
        raise InputFileError(json_path, f"cannot read SDF description: {exc}") from None
    try:
        lo = np.asarray(meta["min"], dtype=np.float64).reshape(3)
        hi = np.asarray(meta["max"], dtype=np.float64).reshape(3)
        dim = int(meta["dim"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputFileError(json_path, f"expected {{'min': [3], 'max': [3], 'dim': int}}: {exc}") \
            from None
    try:
        arr = np.load(npy_path, allow_pickle=False)
    except FileNotFoundError:
        raise InputFileError(npy_path, "SDF array file not found") from None
    except (OSError, ValueError) as exc:
        raise InputFileError(npy_path, f"cannot read SDF array: {exc}") from None
    if arr.size != dim ** 3:
        raise InputFileError(npy_path, f"holds {arr.size} values, {json_path.name} says dim {dim} "
                                       f"({dim ** 3} values)")
    try:
        return DenseGrid(np.asarray(arr, np.float32).reshape(dim, dim, dim), lo, hi)
    except ParameterError as exc:
        raise InputFileError(json_path, str(exc)) from None


def save_prox_sdf(grid: DenseGrid, npy_path, json_path) -> None:
    """Write ``grid`` in PROX's format (see ``load_prox_sdf``); parent folders are created."""
    npy_path, json_path = Path(npy_path), Path(json_path)
    npy_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    np.save(npy_path, grid.values.astype(np.float32).reshape(-1))
    with open(json_path, "w", encoding="utf-8") as fh:
        json.dump({"min": [float(x) for x in grid.grid_min],
                   "max": [float(x) for x in grid.grid_max],
                   "dim": int(grid.dim)}, fh)


def mesh_hash(vertices, faces) -> str:
    """Hex SHA-1 of the mesh arrays (as float64 / int64), a cache key."""
    v, f = as_mesh_arrays(vertices, faces)
    h = hashlib.sha1()
    h.update(np.asarray(v.shape, np.int64).tobytes())
    h.update(v.tobytes())
    h.update(f.tobytes())
    return h.hexdigest()


def sdf_cache_path(vertices, faces, cache_dir, dim: int = 128, padding: float = 0.1,
                   sign: str = "fast_winding_number") -> tuple[Path, Path]:
    """(npy_path, json_path) of the cached SDF of this mesh with these settings in ``cache_dir``."""
    key = hashlib.sha1(
        f"{mesh_hash(vertices, faces)}|{int(dim)}|{float(padding)!r}|{sign}".encode()).hexdigest()
    stem = Path(cache_dir) / f"scene_sdf_{key[:20]}"
    return stem.with_name(stem.name + "_sdf.npy"), stem.with_suffix(".json")


def cached_scene_sdf(vertices, faces, cache_dir, dim: int = 128, padding: float = 0.1,
                     sign: str = "fast_winding_number") -> DenseGrid:
    """``compute_scene_sdf`` memoised on disk under ``cache_dir`` (keyed by the mesh arrays and the
    settings); a cached file that cannot be read is recomputed and overwritten."""
    npy, js = sdf_cache_path(vertices, faces, cache_dir, dim, padding, sign)
    if npy.exists() and js.exists():
        try:
            return load_prox_sdf(npy, js)
        except InputFileError:
            pass
    grid = compute_scene_sdf(vertices, faces, dim=dim, padding=padding, sign=sign)
    save_prox_sdf(grid, npy, js)
    return grid


def check_mesh(vertices, faces) -> list[str]:
    """Sanity warnings for a scene mesh (empty list when none), e.g. so a caller can flag
    "scene mesh with holes". Checks: no faces, degenerate faces (repeated index or zero area),
    boundary edges (holes, not watertight), non-manifold edges, inconsistent face winding.
    Raises ParameterError on malformed arrays (see ``as_mesh_arrays``)."""
    v, f = as_mesh_arrays(vertices, faces)
    warnings: list[str] = []
    if len(f) == 0:
        return ["mesh has no faces"]
    tri = v[f]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    scale = float(np.ptp(v, axis=0).max()) or 1.0
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    degenerate = repeated | (area2 <= (1e-9 * scale) ** 2)
    if degenerate.any():
        warnings.append(f"{int(degenerate.sum())} degenerate faces (repeated vertex or zero area)")
    good = f[~repeated]
    directed = np.concatenate([good[:, [0, 1]], good[:, [1, 2]], good[:, [2, 0]]])
    undirected = np.sort(directed, axis=1)
    _, counts = np.unique(undirected, axis=0, return_counts=True)
    n_boundary = int((counts == 1).sum())
    n_nonmanifold = int((counts > 2).sum())
    if n_boundary:
        warnings.append(f"mesh has holes: {n_boundary} boundary edges (not watertight)")
    if n_nonmanifold:
        warnings.append(f"{n_nonmanifold} non-manifold edges (shared by more than two faces)")
    _, dcounts = np.unique(directed, axis=0, return_counts=True)
    n_flip = int((dcounts > 1).sum())
    if n_flip:
        warnings.append(f"inconsistent face winding on {n_flip} edges")
    return warnings
