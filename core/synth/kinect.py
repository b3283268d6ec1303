"""A Kinect-v2-like capture by ray casting: depth, colour, body mask, calibration.

Frames: the IR (depth) camera frame is PROX's "common" frame (IR ``view_mtx`` = [I | 0]);
the colour camera is ``p_color = R_ci p_ir + t_ci`` (its ``view_mtx``); ``cam2world`` maps the
colour camera frame to the world. Images are rendered in the calibrated frame (the one PROX's
keypoints and calibration live in) and mirrored (``cv2.flip(., 1)``) only when written, so that
the reader's flip brings them back.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..data.types import COLOR_SIZE, DEPTH_SIZE
from ..geometry.raycast import RayCaster

# PROX's Kinect colour intrinsics
COLOR_FX, COLOR_FY, COLOR_CX, COLOR_CY = 1060.53, 1060.38, 951.30, 536.77


@dataclass
class Rig:
    """The two cameras. K_* (3, 3), dist_* (5,), R_ci (3, 3), t_ci (3,) metres."""

    K_color: np.ndarray
    dist_color: np.ndarray
    K_ir: np.ndarray
    dist_ir: np.ndarray
    R_ci: np.ndarray
    t_ci: np.ndarray

    def calibration_json(self) -> tuple[dict, dict]:
        """(Color.json, IR.json) dicts in PROX's format."""
        rvec = cv2.Rodrigues(self.R_ci)[0].ravel()
        color = {
            "camera_mtx": self.K_color.tolist(), "k": self.dist_color.tolist(),
            "view_mtx": np.hstack([self.R_ci, self.t_ci[:, None]]).tolist(),
            "R": rvec.tolist(), "T": self.t_ci.tolist(),
            "f": [self.K_color[0, 0], self.K_color[1, 1]], "c": [self.K_color[0, 2], self.K_color[1, 2]],
        }
        ir = {
            "camera_mtx": self.K_ir.tolist(), "k": self.dist_ir.tolist(),
            "view_mtx": np.hstack([np.eye(3), np.zeros((3, 1))]).tolist(),
            "R": [0.0, 0.0, 0.0], "T": [0.0, 0.0, 0.0],
            "f": [self.K_ir[0, 0], self.K_ir[1, 1]], "c": [self.K_ir[0, 2], self.K_ir[1, 2]],
        }
        return color, ir

    def ir_to_color(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R_ci, self.t_ci
        return T


def make_rig(rng) -> Rig:
    """A Kinect v2-like rig: PROX's colour intrinsics; depth 512x424 with its own intrinsics,
    radial distortion and a ~5 cm baseline to the colour camera."""
    K_color = np.array([[COLOR_FX, 0, COLOR_CX], [0, COLOR_FY, COLOR_CY], [0, 0, 1.0]])
    f_ir = 365.0 * rng.uniform(0.99, 1.01)
    K_ir = np.array([[f_ir, 0, 256.0 + rng.uniform(-3, 3)], [0, f_ir, 208.0 + rng.uniform(-3, 3)], [0, 0, 1.0]])
    dist_ir = np.array([0.09, -0.27, 0.0, 0.0, 0.09]) * rng.uniform(0.9, 1.1)
    from scipy.spatial.transform import Rotation

    R_ci = Rotation.from_rotvec(rng.normal(0, 0.004, 3)).as_matrix()
    t_ci = np.array([-0.052, 0.0, 0.0]) + rng.normal(0, 0.002, 3)
    return Rig(K_color, np.zeros(5), K_ir, dist_ir, R_ci, t_ci)


def look_at(camera: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(4, 4) cam2world of an OpenCV camera (x right, y down, z forward) at ``camera`` looking at
    ``target`` (world frame, z up)."""
    z = target - camera
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = camera
    return T


def pixel_rays(K: np.ndarray, dist: np.ndarray, width: int, height: int, scale: float = 1.0) -> np.ndarray:
    """(H', W', 3) undistorted ray directions (x, y, 1) in the camera frame for every pixel of an
    image rendered at ``scale`` times the camera's resolution (pixel centres of the full image)."""
    w, h = int(round(width * scale)), int(round(height * scale))
    u = (np.arange(w) + 0.5) / scale - 0.5
    v = (np.arange(h) + 0.5) / scale - 0.5
    uu, vv = np.meshgrid(u, v)
    uv = np.stack([uu, vv], -1).reshape(-1, 1, 2).astype(np.float64)
    if np.any(dist):
        xy = cv2.undistortPoints(uv, K, dist).reshape(h, w, 2)
    else:
        xy = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1]], -1)
    return np.concatenate([xy, np.ones((h, w, 1))], -1)


def cast(caster: RayCaster, T_world_cam: np.ndarray, rays_cam: np.ndarray):
    """Cast camera rays (H, W, 3) into the world: (z-depth (H, W) metres in the camera frame,
    inf where missed; triangle ids (H, W), -1 where missed; unit world directions (H, W, 3))."""
    h, w, _ = rays_cam.shape
    d_cam = rays_cam.reshape(-1, 3)
    norm = np.linalg.norm(d_cam, axis=1)
    d_world = (d_cam / norm[:, None]) @ T_world_cam[:3, :3].T
    dist, tri = caster.first_hit(np.broadcast_to(T_world_cam[:3, 3], d_world.shape), d_world)
    z = dist / norm  # rays are (x, y, 1): z = distance / |ray|
    return z.reshape(h, w), tri.reshape(h, w), d_world.reshape(h, w, 3)


def kinect_depth_noise(z: np.ndarray, tri: np.ndarray, dirs: np.ndarray, normals: np.ndarray,
                       rng, level: float) -> np.ndarray:
    """Kinect v2-like artefacts on an ideal z-depth image (metres; 0 = no reading).

    level 0 = ideal. Otherwise: axial noise sigma = level * (1.2 mm + 1.9 mm (z - 0.4)^2),
    missing readings at grazing angles and beyond 4.5 m, 1 % random dropouts, and flying pixels
    (mixtures of foreground and background) at depth discontinuities.
    """
    out = np.where(np.isfinite(z), z, 0.0)
    if level <= 0:
        return out
    hit = tri >= 0
    cosang = np.zeros_like(out)
    cosang[hit] = np.abs((normals[tri[hit]] * dirs[hit]).sum(-1))
    out = out + rng.normal(0, 1, out.shape) * level * (0.0012 + 0.0019 * (out - 0.4) ** 2)
    missing = (~hit) | (cosang < 0.08) | (out > 4.5) | (rng.random(out.shape) < 0.01 * level)
    # flying pixels: where a neighbour differs by > 10 cm, sometimes a mix of the two
    right = np.zeros_like(out, dtype=bool)
    right[:, :-1] = np.abs(np.diff(out, axis=1)) > 0.1
    fly = right & (rng.random(out.shape) < 0.3 * min(level, 1.0))
    mix = rng.random(out.shape)
    neighbour = np.roll(out, -1, axis=1)
    out = np.where(fly, mix * out + (1 - mix) * neighbour, out)
    out[missing] = 0.0
    return np.clip(out, 0.0, None)


def mask_errors(mask: np.ndarray, rng, level: float) -> np.ndarray:
    """Body-index-like mask errors: a random dilation or erosion of a few pixels and a few
    spurious blobs at the border. ``mask`` (H, W) bool; level 0 = exact."""
    if level <= 0 or not mask.any():
        return mask
    m: np.ndarray = mask.astype(np.uint8)
    k = int(rng.integers(-6, 7) * min(level, 1.5))
    if k:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(k) + 1, 2 * abs(k) + 1))
        m = cv2.dilate(m, kernel) if k > 0 else cv2.erode(m, kernel)
    ys, xs = np.nonzero(mask)
    for _ in range(int(rng.integers(0, 4))):
        i = rng.integers(len(ys))
        r = int(rng.integers(5, 25))
        # a scalar colour (OpenCV takes one for a one-channel image); the stubs want a sequence
        cv2.circle(m, (int(xs[i]), int(ys[i])), r, int(rng.random() < 0.5), -1)  # type: ignore[call-overload]
    return m.astype(bool)


def shade(labels_per_face: np.ndarray, tri: np.ndarray, dirs: np.ndarray, normals: np.ndarray,
          colors: dict, rng) -> np.ndarray:
    """(H, W, 3) uint8 RGB Lambert shading with a head-light, per-object base colours."""
    h, w = tri.shape
    img = np.zeros((h, w, 3))
    hit = tri >= 0
    n = normals[tri[hit]]
    lam = np.abs((n * dirs[hit]).sum(-1))
    base = np.array([colors.get(lab, (0.5, 0.5, 0.5)) for lab in labels_per_face])[tri[hit]]
    img[hit] = base * (0.3 + 0.7 * lam[:, None])
    img[~hit] = (0.1, 0.1, 0.12)
    img += rng.normal(0, 0.01, img.shape)
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


def unit_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    n = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    return n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-12)


def render_frame(scene_v, scene_f, scene_labels, body_v, body_f, rig: Rig, cam2world: np.ndarray,
                 rng, depth_noise: float, mask_noise: float, color_scale: float = 0.25,
                 colors: dict | None = None, caches: dict | None = None):
    """Render one capture. Returns dict with, in the calibrated (un-mirrored) frame:
    depth_m (424, 512) float32, color (1080, 1920, 3) uint8 RGB, mask (1080, 1920) bool (with
    errors), mask_true (1080, 1920) bool, body_hit_depth (424, 512) bool."""
    from .scenes import COLORS

    colors = colors or COLORS
    V = np.concatenate([scene_v, body_v])
    F = np.concatenate([scene_f, body_f + len(scene_v)])
    labels = np.concatenate([scene_labels, np.array(["body"] * len(body_f))])
    n_scene_faces = len(scene_f)
    caster = RayCaster(V, F)
    normals = unit_normals(V, F)
    caches = caches if caches is not None else {}
    key_ir = ("ir", rig.K_ir.tobytes(), rig.dist_ir.tobytes())
    if key_ir not in caches:
        caches[key_ir] = pixel_rays(rig.K_ir, rig.dist_ir, *DEPTH_SIZE)
    key_c = ("color", color_scale)
    if key_c not in caches:
        caches[key_c] = pixel_rays(rig.K_color, rig.dist_color, *COLOR_SIZE, scale=color_scale)
    T_world_ir = cam2world @ rig.ir_to_color()
    z, tri, dirs = cast(caster, T_world_ir, caches[key_ir])
    depth = kinect_depth_noise(z, tri, dirs, normals, rng, depth_noise).astype(np.float32)
    zc, tric, dirsc = cast(caster, cam2world, caches[key_c])
    color_small = shade(labels, tric, dirsc, normals, colors, rng)
    body_small = (tric >= n_scene_faces).astype(np.uint8)
    color = cv2.resize(color_small, COLOR_SIZE, interpolation=cv2.INTER_LINEAR)
    mask_true = cv2.resize(body_small, COLOR_SIZE, interpolation=cv2.INTER_NEAREST).astype(bool)
    mask = mask_errors(mask_true, rng, mask_noise)
    return {"depth_m": depth, "color": color, "mask": mask, "mask_true": mask_true,
            "body_hit_depth": tri >= n_scene_faces}
