"""A room mesh of your own (``.ply`` / ``.obj``, z up, metres) placed on the capture: the colour
camera's pose in the mesh's frame (cam2world) by ICP of the first frame's room points (the
depth outside the person) onto the mesh surface.

The start: the capture's floor (``room.find_floor``) laid on the mesh's floor (the lowest
large level of its upward-facing triangles) fixes tilt and height; the remaining turn about z
and the position on the floor are searched on a coarse grid, each start refined by a short
point-to-point ICP onto surface samples; the five best are refined by point-to-plane ICP onto
the triangles, and the one that fits best is kept. The alignment is refused (``InputFileError`` naming the mesh)
when too few points end near the surface or their distance is too large.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FZError, InputFileError
from .room import Floor, cam2world_from_floor, to_frame

MAX_RMS_M = 0.05  # inlier rms above this: the mesh does not fit the capture
MIN_INLIER_FRACTION = 0.6  # fraction of room points within INLIER_M of the surface after ICP
INLIER_M = 0.10


@dataclass
class Alignment:
    """cam2world (4, 4) colour camera -> mesh frame; rms metres of the inlier distances;
    inlier_fraction of the room points within ``INLIER_M``; points: how many were used."""

    cam2world: np.ndarray
    rms: float
    inlier_fraction: float
    points: int


def _rigid(X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation and translation with ``Y ~ R X + t`` (Kabsch, det +1)."""
    mx, my = X.mean(0), Y.mean(0)
    U, _, Vt = np.linalg.svd((Y - my).T @ (X - mx))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return R, my - R @ mx


def icp(src: np.ndarray, closest, T0: np.ndarray, iterations: int,
        trim_m: float) -> tuple[np.ndarray, float, float]:
    """Point-to-point ICP of (N, 3) ``src`` onto a surface, from (4, 4) ``T0``; ``closest(points)``
    gives ((N,) distances, (N, 3) closest surface points, (N, 3) unit normals there); pairs further
    than ``trim_m``, or on a surface facing away from the camera, are left out. Returns (T, rms of inliers, inlier fraction at ``INLIER_M``)."""
    T = T0.copy()
    for _ in range(iterations):
        p = to_frame(src, T)
        dist, near, nrm = closest(p)
        keep = (dist < trim_m) & (((T[:3, 3] - near) * nrm).sum(1) > 0)  # seen surfaces face the camera
        if keep.sum() < 10:
            break
        R, t = _rigid(p[keep], near[keep])
        step = np.eye(4)
        step[:3, :3], step[:3, 3] = R, t
        T = step @ T
    dist = closest(to_frame(src, T))[0]
    inl = dist < INLIER_M
    rms = float(np.sqrt(np.mean(dist[inl] ** 2))) if inl.any() else float("inf")
    return T, rms, float(inl.mean())


def icp_plane(src: np.ndarray, closest, T0: np.ndarray, iterations: int,
              trim_m: float) -> tuple[np.ndarray, float, float]:
    """Point-to-plane ICP (linearised rotation, one 6x6 solve a step) of (N, 3) ``src`` from
    (4, 4) ``T0``; ``closest(points)`` gives ((N,) distances, (N, 3) closest points, (N, 3) unit
    normals there). It slides along walls and floors where point-to-point crawls. Returns
    (T, rms of inliers, inlier fraction at ``INLIER_M``)."""
    T = T0.copy()
    for _ in range(iterations):
        p = to_frame(src, T)
        dist, near, nrm = closest(p)
        keep = dist < trim_m
        if keep.sum() < 10:
            break
        # only surfaces that face the camera can have been seen (not the back of a thin wall)
        keep &= ((T[:3, 3] - near) * nrm).sum(1) > 0
        if keep.sum() < 10:
            break
        p, q, n = p[keep], near[keep], nrm[keep]
        A = np.hstack([np.cross(p, n), n])
        b = ((q - p) * n).sum(1)
        x = np.linalg.lstsq(A, b, rcond=None)[0]
        import cv2

        step = np.eye(4)
        step[:3, :3] = cv2.Rodrigues(x[:3].reshape(3, 1))[0]
        step[:3, 3] = x[3:]
        T = step @ T
        if np.abs(x).max() < 1e-6:
            break
    dist = closest(to_frame(src, T))[0]
    inl = dist < INLIER_M
    rms = float(np.sqrt(np.mean(dist[inl] ** 2))) if inl.any() else float("inf")
    return T, rms, float(inl.mean())


def mesh_floor_z(vertices: np.ndarray, faces: np.ndarray) -> float:
    """The mesh's floor height, metres: the lowest 2 cm level of its upward-facing triangles
    (normal within 25 degrees of +z) that holds at least 20 % of their area."""
    V = np.asarray(vertices, np.float64)
    tri = V[np.asarray(faces, np.int64)]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(n, axis=1)
    up = n[:, 2] > 0.9 * np.maximum(area, 1e-12)
    if not up.any():
        return float(V[:, 2].min())
    z, w = tri[up, :, 2].mean(1), area[up]
    bins = max(int((z.max() - z.min()) / 0.02), 1)
    hist, edges = np.histogram(z, bins=bins, weights=w)
    big = np.flatnonzero(hist >= 0.2 * w.sum())
    i = big[0] if len(big) else int(np.argmax(hist))
    return float(np.average(z[(z >= edges[i]) & (z <= edges[i + 1])], weights=w[(z >= edges[i]) & (z <= edges[i + 1])]))


def align_mesh(mesh_path, vertices: np.ndarray, faces: np.ndarray, room_points: np.ndarray, floor: Floor,
               rng=None, yaw_steps: int = 12, grid: int = 5) -> Alignment:
    """Place the mesh (world frame, z up) on the capture. ``room_points`` (N, 3) colour camera
    frame, metres (the first frame's depth outside the person); ``floor`` the capture's floor.
    ``InputFileError`` naming ``mesh_path`` when the alignment fails."""
    import trimesh
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0) if rng is None else rng
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    samples, sample_face = trimesh.sample.sample_surface_even(mesh, 60000, seed=0)
    target = np.asarray(samples, np.float64)
    tree = cKDTree(target)
    sample_normals = np.asarray(mesh.face_normals, np.float64)[np.asarray(sample_face)]

    def nearest_sample(p):  # the coarse search: the nearest of the surface samples (within 0.5 m)
        dist, idx = tree.query(p, distance_upper_bound=0.5)
        idx = np.minimum(idx, len(target) - 1)
        return dist, target[idx], sample_normals[idx]

    V64, F64 = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    tri = V64[F64]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)

    def nearest_surface(p):  # the refinement: the exact closest point on the triangles
        import igl

        d2, face, near = igl.point_mesh_squared_distance(np.ascontiguousarray(p), V64, F64)
        return np.sqrt(d2), near, normals[face]
    pts = np.asarray(room_points, np.float64)
    if len(pts) < 200:
        raise FZError(f"too few room points ({len(pts)}) in the first frame to align {mesh_path}")
    coarse = pts[rng.choice(len(pts), min(1500, len(pts)), replace=False)]
    fine = pts[rng.choice(len(pts), min(8000, len(pts)), replace=False)]
    base = cam2world_from_floor(floor)  # camera at (0, 0, h) above its floor, z up
    lift = mesh_floor_z(vertices, faces)
    lo, hi = target.min(0), target.max(0)
    starts = []
    for k in range(yaw_steps):
        a = 2 * np.pi * k / yaw_steps
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
        for x in np.linspace(lo[0], hi[0], grid + 2)[1:-1]:
            for y in np.linspace(lo[1], hi[1], grid + 2)[1:-1]:
                T0 = np.eye(4)
                T0[:3, :3] = Rz
                T0[:3, 3] = [x, y, lift]
                T0 = T0 @ base
                T, rms, frac = icp(coarse, nearest_sample, T0, 8, 0.5)
                starts.append((frac - rms, T))
    starts.sort(key=lambda s: -s[0])
    results = []
    for _, T in starts[:5]:  # the five best starts, refined onto the triangles
        T, _, _ = icp_plane(fine, nearest_surface, T, 10, 0.3)
        results.append(icp_plane(fine, nearest_surface, T, 15, 0.08))
    T, rms, frac = max(results, key=lambda r: r[2] - r[1])
    if frac < MIN_INLIER_FRACTION or rms > MAX_RMS_M:
        raise InputFileError(Path(mesh_path), f"the scene mesh does not align with the capture: after ICP "
                                              f"{frac:.0%} of the first frame's room points lie within "
                                              f"{INLIER_M * 100:.0f} cm of it (need {MIN_INLIER_FRACTION:.0%}), rms "
                                              f"{rms * 100:.1f} cm (at most {MAX_RMS_M * 100:.0f} cm); is it the "
                                              "same room, in metres, z up?")
    return Alignment(T, rms, frac, len(fine))
