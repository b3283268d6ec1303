"""The room from the capture itself: the far depth of each pixel over the sequence where the
pixel is not the person, back-projected and meshed; its floor plane; the z-up world frame.

Frames: the depth camera (OpenCV, metres), the colour camera (``depth_to_color`` maps the
first to the second), the world (z up, origin on the floor below the colour camera, x along the
colour camera's x projected on the floor).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..data.types import CameraIntrinsics
from ..errors import FZError

PERSON_DILATE_PX = 9  # colour pixels around the person mask that never count as room
SLAB_THICKNESS_M = 0.3  # the room surface is closed into a slab this deep behind it (a signed distance needs a closed mesh)
FLOOR_INLIER_M = 0.03
FLOOR_MAX_TILT_DEG = 40.0
FLOOR_MIN_SHARE = 0.2  # a floor holds at least this share of the biggest horizontal plane's points (a bed can be bigger)  # the floor's normal is within this of the camera's up (-y)


def depth_points(depth_m: np.ndarray, cam: CameraIntrinsics) -> np.ndarray:
    """(H, W) metres on a distortion-free pinhole -> (H, W, 3) float64 points, camera frame."""
    h, w = depth_m.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    d = depth_m.astype(np.float64)
    return np.stack([(u - cam.cx) / cam.fx * d, (v - cam.cy) / cam.fy * d, d], axis=-1)


def dilate_mask(mask: np.ndarray, radius: int) -> np.ndarray:
    """(H, W) bool or uint8 mask dilated by a disc of ``radius`` pixels, computed on the mask's
    bounding box only (a person covers a small part of a 1920x1080 image). Returns (H, W) bool."""
    m = np.asarray(mask).astype(bool)
    out = np.zeros(m.shape, bool)
    ys, xs = np.nonzero(m)
    if len(ys) == 0:
        return out
    y0, y1 = max(ys.min() - radius, 0), min(ys.max() + radius + 1, m.shape[0])
    x0, x1 = max(xs.min() - radius, 0), min(xs.max() + radius + 1, m.shape[1])
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    out[y0:y1, x0:x1] = cv2.dilate(m[y0:y1, x0:x1].astype(np.uint8), kernel) > 0
    return out


def person_in_depth(depth_m: np.ndarray, depth_cam: CameraIntrinsics, depth_to_color: np.ndarray,
                    mask_color: np.ndarray, color_cam: CameraIntrinsics, dilate_px: int = PERSON_DILATE_PX) -> np.ndarray:
    """(H, W) bool: depth pixels whose point lands on the (dilated) colour person mask.
    depth_m on ``depth_cam``, mask_color (H', W') bool on ``color_cam`` (both distortion-free)."""
    m = dilate_mask(mask_color, dilate_px) if dilate_px > 0 else np.asarray(mask_color, bool)
    p = depth_points(depth_m, depth_cam).reshape(-1, 3) @ depth_to_color[:3, :3].T + depth_to_color[:3, 3]
    out = np.zeros(depth_m.size, bool)
    ok = (depth_m.reshape(-1) > 0) & (p[:, 2] > 1e-3)
    u = np.round(p[ok, 0] / p[ok, 2] * color_cam.fx + color_cam.cx).astype(np.int64)
    v = np.round(p[ok, 1] / p[ok, 2] * color_cam.fy + color_cam.cy).astype(np.int64)
    inside = (u >= 0) & (u < color_cam.width) & (v >= 0) & (v < color_cam.height)
    hit = np.zeros(len(u), bool)
    hit[inside] = m[v[inside], u[inside]] > 0
    out[np.flatnonzero(ok)] = hit
    return out.reshape(depth_m.shape)


class FarDepth:
    """Running per-pixel far depth of the room: ``add(depth, person)`` per frame, ``depth`` the
    (H, W) float32 metres so far (0 where the room was never seen)."""

    def __init__(self, shape: tuple[int, int]):
        self.depth = np.zeros(shape, np.float32)
        self.frames = 0

    def add(self, depth_m: np.ndarray, person: np.ndarray | None) -> None:
        d = np.where(depth_m > 0, depth_m, 0).astype(np.float32)
        if person is not None:
            d[person] = 0
        np.maximum(self.depth, d, out=self.depth)
        self.frames += 1


def depth_mesh(depth_m: np.ndarray, cam: CameraIntrinsics, stride: int = 2,
               thickness: float = SLAB_THICKNESS_M) -> tuple[np.ndarray, np.ndarray]:
    """A closed mesh of a depth image: the visible surface (2x2 pixel quads whose depths agree, none
    touching another at a corner only), a copy ``thickness`` metres further along each ray, and walls along the open
    edges, so inside = just behind the surface.

    Returns ((V, 3) float32 vertices, camera frame, metres; (F, 3) int64 faces, outward normals).
    """
    d = depth_m[::stride, ::stride].astype(np.float64)
    h, w = d.shape
    sub = CameraIntrinsics(cam.fx / stride, cam.fy / stride, cam.cx / stride, cam.cy / stride, w, h, cam.dist)
    pts = depth_points(d, sub).reshape(-1, 3)
    idx = np.arange(h * w).reshape(h, w)
    a, b, c, e = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    dz = d.reshape(-1)

    def ok(*ids):
        z = np.stack([dz[i] for i in ids])
        return np.all(z > 0, axis=0) & (z.max(0) - z.min(0) < 0.03 + 0.04 * z.max(0))

    # whole quads of 4 valid, depth-consistent pixels; where two quads touch only at a corner the
    # surface is pinched there (and its walls would share an edge among 4 faces), so one goes
    quad = ok(a, b, c, e).reshape(h - 1, w - 1)
    for _ in range(8):
        d1 = quad[:-1, :-1] & quad[1:, 1:] & ~quad[:-1, 1:] & ~quad[1:, :-1]
        d2 = quad[:-1, 1:] & quad[1:, :-1] & ~quad[:-1, :-1] & ~quad[1:, 1:]
        if not (d1.any() or d2.any()):
            break
        quad[:-1, :-1] &= ~d1
        quad[:-1, 1:] &= ~d2
    q = quad.reshape(-1)
    # (a, c, b) and (b, c, e): normals towards the camera (image x right, y down, z forward)
    tris = np.concatenate([np.stack([a, c, b], 1)[q], np.stack([b, c, e], 1)[q]])
    if len(tris) == 0:
        raise FZError("the room has no surface (no depth outside the person in any frame)")
    used = np.unique(tris)
    remap = -np.ones(h * w, np.int64)
    remap[used] = np.arange(len(used))
    front = pts[used]
    back = front * ((front[:, 2] + thickness) / front[:, 2])[:, None]
    n = len(used)
    ft = remap[tris]
    bt = ft[:, [0, 2, 1]] + n
    # open edges: directed edges of the front faces whose reverse is not also there
    edges = np.concatenate([ft[:, [0, 1]], ft[:, [1, 2]], ft[:, [2, 0]]])
    key = edges[:, 0] * (2 * n) + edges[:, 1]
    rkey = edges[:, 1] * (2 * n) + edges[:, 0]
    open_e = edges[~np.isin(key, rkey)]
    i, j = open_e[:, 0], open_e[:, 1]
    walls = np.concatenate([np.stack([j, i, i + n], 1), np.stack([j, i + n, j + n], 1)])
    return np.concatenate([front, back]).astype(np.float32), np.concatenate([ft, bt, walls]).astype(np.int64)


@dataclass
class Floor:
    """The floor plane in the colour camera frame: ``normal`` (3,) unit, pointing up (towards
    the camera), ``offset`` metres (``normal . p + offset = 0`` on the floor; the camera's height
    above it), inliers / points used, rms (metres) of the inliers' distances."""

    normal: np.ndarray
    offset: float
    inliers: int
    points: int
    rms: float


def find_floor(points: np.ndarray, rng=None, iterations: int = 600, inlier_m: float = FLOOR_INLIER_M,
               max_tilt_deg: float = FLOOR_MAX_TILT_DEG) -> Floor:
    """RANSAC for the floor among (N, 3) room points (colour camera frame, metres): of the planes
    tilted at most ``max_tilt_deg`` from the camera's up (-y) the one with the most inliers, then
    the lowest level parallel to it (a histogram of the points' heights along its normal) that
    holds at least a fifth as many points (and 3 % of all); refined by least squares on its inliers.
    ``FZError`` when no such plane holds 3 % of the points."""
    rng = np.random.default_rng(0) if rng is None else rng
    pts = np.asarray(points, np.float64)
    if len(pts) > 30000:
        pts = pts[rng.choice(len(pts), 30000, replace=False)]
    if len(pts) < 100:
        raise FZError(f"no floor found: only {len(pts)} room points")
    up = np.array([0.0, -1.0, 0.0])
    cos_max = np.cos(np.deg2rad(max_tilt_deg))
    cands = []
    for _ in range(iterations):
        p = pts[rng.integers(0, len(pts), 3)]
        n = np.cross(p[1] - p[0], p[2] - p[0])
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n /= norm
        if n @ up < 0:
            n = -n
        if n @ up < cos_max:
            continue
        off = -float(n @ p[0])
        if off <= 0:  # the camera must be above the plane
            continue
        count = int(np.count_nonzero(np.abs(pts @ n + off) < inlier_m))
        cands.append((count, off, n))
    if not cands:
        raise FZError("no floor found: no near-horizontal plane below the camera in the depth")
    best, off, n = max(cands, key=lambda c: c[0])
    if best < 0.03 * len(pts):
        raise FZError(f"no floor found: the best horizontal plane holds {best} of {len(pts)} room points")
    # levels parallel to the biggest horizontal plane (a floor, a bed, a table top are): a histogram
    # of the points' depth below the camera along its normal; the floor is the lowest level that
    # holds a fifth of its points (and 3 % of all). A small floor seen past a big bed is rarely
    # hit by three random samples, so it is looked for this way, not among the RANSAC planes.
    depth_below = -(pts @ n)
    bins = np.arange(off - 3.0, depth_below.max() + inlier_m, inlier_m)
    if len(bins) > 2:
        hist, edges = np.histogram(depth_below, bins=bins)
        counts = hist + np.r_[hist[1:], 0]  # two bins together: a level straddling a bin edge
        need = max(FLOOR_MIN_SHARE * best, 0.03 * len(pts))
        levels = np.flatnonzero(counts >= need)
        if len(levels) and edges[levels[-1]] + inlier_m > off + 0.1:
            i = levels[-1]
            sel = (depth_below >= edges[i]) & (depth_below < edges[i] + 2 * inlier_m)
            off = float(np.median(depth_below[sel]))
    for band in (inlier_m, 0.7 * inlier_m, 0.5 * inlier_m, 0.5 * inlier_m):  # least squares on a narrowing band
        inl = pts[np.abs(pts @ n + off) < band]
        c0 = inl.mean(0)
        n = np.linalg.eigh((inl - c0).T @ (inl - c0))[1][:, 0]  # the direction of least spread
        n = n if n @ up > 0 else -n
        off = -float(n @ c0)
    dist = np.abs(pts @ n + off)
    inl = dist < inlier_m
    return Floor(n, off, int(inl.sum()), len(pts), float(np.sqrt(np.mean(dist[inl] ** 2))))


def cam2world_from_floor(floor: Floor) -> np.ndarray:
    """(4, 4) colour camera -> world: z = the floor's normal, origin on the floor below the
    camera (so the camera sits at (0, 0, height)), x = the camera's x projected on the floor."""
    z = floor.normal / np.linalg.norm(floor.normal)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: world axes in the camera frame -> camera to world rotation
    origin = -floor.offset * z  # the foot of the camera on the floor, camera frame
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ origin
    return T


def upright_cam2world() -> np.ndarray:
    """(4, 4) cam2world when no floor is known: the camera's -y is up, at the origin."""
    T = np.eye(4)
    T[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]
    return T


def floor_quad(cam2world: np.ndarray, half_size: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """A closed 10 cm floor slab (world frame, top at z = 0) centred below the camera:
    ((8, 3) float32, (12, 3) int64)."""
    import trimesh

    c = cam2world[:3, 3]
    box = trimesh.creation.box(extents=(2 * half_size, 2 * half_size, 0.1))
    box.apply_translation([c[0], c[1], -0.05])
    return np.asarray(box.vertices, np.float32), np.asarray(box.faces, np.int64)


def to_frame(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(N, 3) points through a (4, 4) transform, float64."""
    return np.asarray(points, np.float64) @ T[:3, :3].T + T[:3, 3]
