"""Volume (internal) points: the body's inside as points, for matching volumes, not surfaces.

docs/method.md, section C. Interpolation pairs are computed once on a model's template at zero
pose: the template is seen from a virtual camera in front of it; up to 1024 visible front
vertices are chosen by farthest-point sampling; from each, a ray continues along the viewing
direction through the body, and the back (non-visible) vertex nearest to where it leaves the
body completes the pair. The internal points are then, for every pair and a = k/7, k = 0..7,
``a * v_front + (1 - a) * v_back``, recomputed from the posed vertices at every evaluation so
that gradients reach pose and shape.
"""
from __future__ import annotations

import numpy as np
import torch

N_INTERP = 8  # points per pair, endpoints included (the reference's choice)


def farthest_point_sampling(points: np.ndarray, k: int, seed: int = 0) -> np.ndarray:
    """Indices (min(k, N),) of ``k`` points of ``points`` (N, 3) chosen by farthest-point sampling."""
    n = len(points)
    if k >= n:
        return np.arange(n)
    rng = np.random.default_rng(seed)
    chosen = np.empty(k, dtype=np.int64)
    chosen[0] = rng.integers(n)
    d = np.linalg.norm(points - points[chosen[0]], axis=1)
    for i in range(1, k):
        chosen[i] = int(np.argmax(d))
        d = np.minimum(d, np.linalg.norm(points - points[chosen[i]], axis=1))
    return chosen


def compute_interpolation_pairs(vertices: np.ndarray, faces: np.ndarray, n_pairs: int = 1024,
                                camera_distance: float = 3.0, seed: int = 0) -> np.ndarray:
    """(P, 2) int64 (front, back) vertex pairs, P <= n_pairs.

    vertices: (V, 3) template, rest pose, canonical frame (y up, +z forward), metres.
    faces: (F, 3) triangles.
    """
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces), process=False)
    centre = mesh.bounds.mean(0)
    camera = centre + np.array([0.0, 0.0, camera_distance])
    v = mesh.vertices
    to_v = v - camera
    dist = np.linalg.norm(to_v, axis=1)
    dirs = to_v / dist[:, None]
    # first hit from the camera towards every vertex: visible if it is the vertex itself
    locs, ray_idx, _ = mesh.ray.intersects_location(np.repeat(camera[None], len(v), 0), dirs, multiple_hits=False)
    first = np.full(len(v), np.inf)
    first[ray_idx] = np.linalg.norm(locs - camera, axis=1)
    facing = (mesh.vertex_normals * -dirs).sum(1) > 0.0
    visible = (first >= dist - 2e-3) & facing
    front = np.flatnonzero(visible)
    back = np.flatnonzero(~visible)
    if len(front) == 0 or len(back) == 0:
        raise ValueError("template has no visible or no hidden vertices: cannot build volume pairs")
    front = front[farthest_point_sampling(v[front], n_pairs, seed)]
    # continue each viewing ray through the body: the exit point is the next hit
    origins = v[front] + dirs[front] * 1e-4
    locs, ray_idx, _ = mesh.ray.intersects_location(origins, dirs[front], multiple_hits=False)
    from scipy.spatial import cKDTree

    tree = cKDTree(v[back])
    _, nn = tree.query(locs)
    pairs = np.stack([front[ray_idx], back[nn]], axis=1).astype(np.int64)
    # drop degenerate pairs (the exit right next to the entry) and pairs whose segment leaves
    # the body (rays that cross the mouth or eye cavities, or graze fingers): every interior
    # interpolation point must be inside the template by its generalised winding number
    length = np.linalg.norm(v[pairs[:, 0]] - v[pairs[:, 1]], axis=1)
    pairs = pairs[length > 5e-3]
    return pairs[_interior_inside(v, np.asarray(faces), pairs)]


def _interior_inside(v: np.ndarray, faces: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """(P,) bool: all interior interpolation points of each pair are inside the mesh."""
    import igl

    a = np.linspace(0.0, 1.0, N_INTERP)[1:-1]
    pts = a[None, :, None] * v[pairs[:, 0]][:, None] + (1 - a)[None, :, None] * v[pairs[:, 1]][:, None]
    w = igl.fast_winding_number(v.astype(np.float64), faces.astype(np.int64), pts.reshape(-1, 3))
    return (np.asarray(w).reshape(len(pairs), -1) > 0.5).all(1)


def internal_points(vertices: torch.Tensor, pairs: torch.Tensor, n_interp: int = N_INTERP) -> torch.Tensor:
    """(B, P * n_interp, 3) internal points from posed ``vertices`` (B, V, 3) and ``pairs`` (P, 2).

    Same frame and units as ``vertices``; differentiable w.r.t. them.
    """
    a = torch.linspace(0.0, 1.0, n_interp, dtype=vertices.dtype, device=vertices.device)  # (K,)
    vf = vertices[:, pairs[:, 0]]  # (B, P, 3)
    vb = vertices[:, pairs[:, 1]]
    pts = a[None, None, :, None] * vf[:, :, None] + (1.0 - a)[None, None, :, None] * vb[:, :, None]
    return pts.reshape(vertices.shape[0], -1, 3)


def cached_volume_pairs(vertices: np.ndarray, faces: np.ndarray, tag: str, progress=None) -> np.ndarray:
    """Interpolation pairs for a template that ships none (e.g. the user's SMPL-X file),
    computed once and cached in the engine's cache folder (``core/paths.py``: the user's cache,
    never the repository or the extension, since they derive from a licensed model), keyed by a
    hash of the template. ``progress(msg)`` is told when they are computed (a few seconds)."""
    import hashlib
    import time

    from .. import paths

    h = hashlib.sha1(np.ascontiguousarray(vertices, np.float32).tobytes() + np.ascontiguousarray(faces, np.int64).tobytes()).hexdigest()[:16]
    path = paths.cache_dir() / "volume_pairs" / f"{tag}_{h}.npy"
    if path.exists():
        return np.load(path)
    if progress:
        progress(f"computing the volume pairs of {tag} (first use, a few seconds); cached in {path.parent}")
    t0 = time.perf_counter()
    pairs = compute_interpolation_pairs(vertices, faces)
    if progress:
        progress(f"{len(pairs)} volume pairs of {tag} computed in {time.perf_counter() - t0:.0f} s")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npy")
    np.save(tmp, pairs)
    tmp.replace(path)
    return pairs
