"""Ray casting against a triangle mesh (Embree through trimesh), point visibility, and the room box
that closes a scene for shadow-volume casting.

Frames: whatever frame the mesh is in (the world frame in the engine), metres.
"""
from __future__ import annotations

import warnings

import numpy as np

from ..errors import ParameterError
from .sdf import as_mesh_arrays


def _rays(origins, dirs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(dirs, dtype=np.float64)
    if o.ndim == 1:
        o = np.broadcast_to(o, d.shape)
    if o.shape != d.shape or o.ndim != 2 or o.shape[1] != 3:
        raise ParameterError(
            f"rays: origins and dirs must both be (N, 3), got {o.shape}, {d.shape}")
    n = np.linalg.norm(d, axis=1)
    ok = n > 0
    du = np.zeros_like(d)
    du[ok] = d[ok] / n[ok, None]
    return np.ascontiguousarray(o), du, ok


class RayCaster:
    """First-hit ray queries against a fixed triangle mesh.

    vertices (V, 3), faces (F, 3): the mesh, metres. Uses Embree (``embreex``) via trimesh's
    ``RayMeshIntersector`` when available; otherwise warns and falls back to a vectorised
    numpy Moeller-Trumbore test over all triangles (O(N F), fine for small meshes only; trimesh's
    own triangle intersector needs ``rtree``, which the engine does not ship).
    ``backend`` forces "embree" or "numpy". Embree computes in float32: distances carry an error of
    about 1e-6 times the mesh size.
    """

    def __init__(self, vertices, faces, backend: str | None = None):
        import trimesh

        v, f = as_mesh_arrays(vertices, faces)
        if len(f) == 0:
            raise ParameterError("RayCaster: the mesh has no faces")
        self.vertices, self.faces = v, f
        self._tri = v[f]                                             # (F, 3, 3)
        n = np.cross(self._tri[:, 1] - self._tri[:, 0], self._tri[:, 2] - self._tri[:, 0])
        self._normals = n                                            # unnormalised, (F, 3)
        self._intersector = None
        self.backend = "numpy"
        if backend not in (None, "embree", "numpy"):
            raise ParameterError(f"RayCaster backend must be 'embree' or 'numpy', got {backend!r}")
        if backend in (None, "embree"):
            try:
                from trimesh.ray.ray_pyembree import RayMeshIntersector

                mesh = trimesh.Trimesh(v, f, process=False, validate=False)
                self._intersector = RayMeshIntersector(mesh)
                self._intersector.intersects_first(np.zeros((1, 3)), np.ones((1, 3)))  # build BVH
                self.backend = "embree"
            except ImportError as exc:
                if backend == "embree":
                    raise
                warnings.warn(f"Embree unavailable ({exc}); ray casting falls back to a slow "
                              "numpy intersector", RuntimeWarning, stacklevel=2)

    def first_hit(self, origins, dirs) -> tuple[np.ndarray, np.ndarray]:
        """First intersection along each ray.

        origins (N, 3) (or (3,) shared), dirs (N, 3) (need not be unit; zero -> miss).
        Returns (distance (N,) float64 metres along the unit direction, inf if missed;
        triangle index (N,) int64, -1 if missed).
        """
        o, d, ok = _rays(origins, dirs)
        if len(o) == 0:
            return np.zeros(0), np.zeros(0, dtype=np.int64)
        if self._intersector is not None:
            tri = np.asarray(self._intersector.intersects_first(o, np.where(ok[:, None], d, 1.0)),
                             dtype=np.int64)
            tri[~ok] = -1
            dist = np.full(len(o), np.inf)
            hit = tri >= 0
            # exact float64 distance to the plane of the reported triangle
            nrm = self._normals[tri[hit]]
            den = np.einsum("ij,ij->i", nrm, d[hit])
            num = np.einsum("ij,ij->i", nrm, self._tri[tri[hit], 0] - o[hit])
            with np.errstate(divide="ignore", invalid="ignore"):
                t = num / den
            # grazing hits: fall back to the projection of the triangle centroid on the ray
            bad = ~np.isfinite(t) | (np.abs(den) < 1e-12 * np.linalg.norm(nrm, axis=1))
            if bad.any():
                c = self._tri[tri[hit][bad]].mean(1)
                t[bad] = np.einsum("ij,ij->i", c - o[hit][bad], d[hit][bad])
            dist[hit] = np.maximum(t, 0.0)
            return dist, tri
        dist, tri = _moller_trumbore(o, d, self._tri)
        dist[~ok] = np.inf
        tri[~ok] = -1
        return dist, tri

    def first_hit_distance(self, origins, dirs) -> np.ndarray:
        """(N,) float64 metres to the first hit along each ray (dirs normalised), inf if missed."""
        return self.first_hit(origins, dirs)[0]

    def visible(self, points, camera_center, eps: float = 0.01) -> np.ndarray:
        """(N,) bool: True where the segment camera -> point is not blocked by the mesh, i.e. the
        first hit from ``camera_center`` (3,) toward the point is not closer than its distance
        minus ``eps`` metres (so points on the mesh itself count as visible)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        c = np.asarray(camera_center, dtype=np.float64).reshape(3)
        dirs = p - c
        dist = np.linalg.norm(dirs, axis=1)
        hit = self.first_hit_distance(np.broadcast_to(c, p.shape), dirs)
        return (hit >= dist - eps) | (dist <= eps)


def _moller_trumbore(o, d, tri, chunk: int = 1 << 22):
    """Brute-force first hit of rays (N, 3) against triangles (F, 3, 3); returns (dist, tri idx)."""
    n, nf = len(o), len(tri)
    best = np.full(n, np.inf)
    best_i = np.full(n, -1, dtype=np.int64)
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    rows = max(1, chunk // max(nf, 1))
    for s in range(0, n, rows):
        oo, dd = o[s:s + rows, None], d[s:s + rows, None]         # (n, 1, 3)
        pv = np.cross(dd, e2[None])                               # (n, F, 3)
        det = np.einsum("nfk,fk->nf", pv, e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tv = oo - tri[None, :, 0]
            u = np.einsum("nfk,nfk->nf", tv, pv) * inv
            qv = np.cross(tv, e1[None])
            v = np.einsum("nfk,nk->nf", qv, dd[:, 0]) * inv
            t = np.einsum("nfk,fk->nf", qv, e2) * inv
        tol = 1e-9
        ok = (np.abs(det) > 1e-15) & (u >= -tol) & (v >= -tol) & (u + v <= 1 + tol) & (t >= 0)
        t = np.where(ok, t, np.inf)
        i = np.argmin(t, axis=1)
        tb = t[np.arange(len(i)), i]
        best[s:s + rows] = tb
        best_i[s:s + rows] = np.where(np.isfinite(tb), i, -1)
    return best, best_i


def room_box(vertices, margin: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Four walls and a ceiling (no floor) of the axis-aligned box around ``vertices`` (M, 3)
    grown by ``margin`` metres on every side; z is up. Triangles face inward (their right-handed
    normals point into the box), so rays from inside hit them front-on.

    Returns vertices (8, 3) float64 and faces (10, 3) int64.
    """
    p = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        raise ParameterError("room_box: no vertices to bound")
    lo, hi = p.min(0) - float(margin), p.max(0) + float(margin)
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]])
    f = np.array([
        [0, 4, 5], [0, 5, 1],   # wall y = y0, normal +y
        [1, 5, 6], [1, 6, 2],   # wall x = x1, normal -x
        [2, 6, 7], [2, 7, 3],   # wall y = y1, normal -y
        [3, 7, 4], [3, 4, 0],   # wall x = x0, normal +x
        [4, 7, 6], [4, 6, 5],   # ceiling z = z1, normal -z
    ], dtype=np.int64)
    return v, f
