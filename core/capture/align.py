"""A room mesh of your own (``.ply`` / ``.obj``, z up, metres) placed on the capture: the colour
camera's pose in the mesh's frame (cam2world) by ICP of the first frame's room points (the
depth outside the person) onto the mesh surface.

The start: the capture's floor (``room.find_floor``) laid on the mesh's floor (the lowest
large horizontal level of its vertices) fixes tilt and height; the remaining turn about z and
the position on the floor are searched on a coarse grid, each start refined by a short ICP; the
best is refined by a long one. The alignment is refused (``InputFileError`` naming the mesh)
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


def icp(src: np.ndarray, tree, target: np.ndarray, T0: np.ndarray, iterations: int,
        trim_m: float) -> tuple[np.ndarray, float, float]:
    """Point-to-point ICP of (N, 3) ``src`` onto a k-d tree over (M, 3) ``target``, from (4, 4)
    ``T0``; pairs further than ``trim_m`` are left out. Returns (T, rms of inliers, inlier fraction
    at ``INLIER_M``)."""
    T = T0.copy()
    for _ in range(iterations):
        p = to_frame(src, T)
        dist, idx = tree.query(p)
        keep = dist < trim_m
        if keep.sum() < 10:
            break
        R, t = _rigid(p[keep], target[idx[keep]])
        step = np.eye(4)
        step[:3, :3], step[:3, 3] = R, t
        T = step @ T
    dist, _ = tree.query(to_frame(src, T))
    inl = dist < INLIER_M
    rms = float(np.sqrt(np.mean(dist[inl] ** 2))) if inl.any() else float("inf")
    return T, rms, float(inl.mean())


def mesh_floor_z(vertices: np.ndarray) -> float:
    """The lowest z level holding at least 5 % of the vertices (2 cm bins), metres."""
    z = np.asarray(vertices, np.float64)[:, 2]
    hist, edges = np.histogram(z, bins=max(int((z.max() - z.min()) / 0.02), 1))
    big = np.flatnonzero(hist >= 0.05 * len(z))
    i = big[0] if len(big) else int(np.argmax(hist))
    return float((edges[i] + edges[i + 1]) / 2)


def align_mesh(mesh_path, vertices: np.ndarray, faces: np.ndarray, room_points: np.ndarray, floor: Floor,
               rng=None, yaw_steps: int = 12, grid: int = 5) -> Alignment:
    """Place the mesh (world frame, z up) on the capture. ``room_points`` (N, 3) colour camera
    frame, metres (the first frame's depth outside the person); ``floor`` the capture's floor.
    ``InputFileError`` naming ``mesh_path`` when the alignment fails."""
    import trimesh
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0) if rng is None else rng
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    target = np.asarray(trimesh.sample.sample_surface_even(mesh, 60000, seed=0)[0], np.float64) \
        if len(faces) else np.asarray(vertices, np.float64)
    tree = cKDTree(target)
    pts = np.asarray(room_points, np.float64)
    if len(pts) < 200:
        raise FZError(f"too few room points ({len(pts)}) in the first frame to align {mesh_path}")
    coarse = pts[rng.choice(len(pts), min(1500, len(pts)), replace=False)]
    fine = pts[rng.choice(len(pts), min(20000, len(pts)), replace=False)]
    base = cam2world_from_floor(floor)  # camera at (0, 0, h) above its floor, z up
    lift = mesh_floor_z(vertices)
    lo, hi = target.min(0), target.max(0)
    best = None
    for k in range(yaw_steps):
        a = 2 * np.pi * k / yaw_steps
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
        for x in np.linspace(lo[0], hi[0], grid + 2)[1:-1]:
            for y in np.linspace(lo[1], hi[1], grid + 2)[1:-1]:
                T0 = np.eye(4)
                T0[:3, :3] = Rz
                T0[:3, 3] = [x, y, lift]
                T0 = T0 @ base
                T, rms, frac = icp(coarse, tree, target, T0, 8, 0.5)
                score = frac - rms
                if best is None or score > best[0]:
                    best = (score, T)
    assert best is not None
    T, _, _ = icp(fine, tree, target, best[1], 15, 0.3)
    T, rms, frac = icp(fine, tree, target, T, 15, 0.08)
    if frac < MIN_INLIER_FRACTION or rms > MAX_RMS_M:
        raise InputFileError(Path(mesh_path), f"the scene mesh does not align with the capture: after ICP "
                                              f"{frac:.0%} of the first frame's room points lie within "
                                              f"{INLIER_M * 100:.0f} cm of it (need {MIN_INLIER_FRACTION:.0%}), rms "
                                              f"{rms * 100:.1f} cm (at most {MAX_RMS_M * 100:.0f} cm); is it the "
                                              "same room, in metres, z up?")
    return Alignment(T, rms, frac, len(fine))
