"""OpenPose-like 2D keypoints from the true body, and the visible ratio.

Keypoints: BODY_25 projected into the colour image (calibrated frame), with detector-like
noise: visible joints get a few pixels of noise and high confidence; joints hidden by the scene
get more noise, low confidence and are often dropped (0, 0, 0); now and then the left and
right sides are swapped (OpenPose's classic failure, more frequent on back views).

Visible ratio (docs/method.md, section E): the fraction of the body's *self-visible* vertices
(those the depth camera would see with the scene removed) that it still sees with the scene
present. 1 = nothing hidden by furniture, 0 = fully hidden. It ranges over [0, 1] whatever the
viewpoint, unlike the raw fraction of all vertices (at most about a half, the body's front).
"""
from __future__ import annotations

import numpy as np

from ..body.base import BODY25_MIRROR
from ..data.types import COLOR_SIZE
from ..geometry.raycast import RayCaster


def project(points_world: np.ndarray, cam2world: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points (N, 3) -> (pixels (N, 2), depth (N,) metres) in the colour camera (no distortion)."""
    T = np.linalg.inv(cam2world)
    pc = points_world @ T[:3, :3].T + T[:3, 3]
    z = pc[:, 2]
    uv = (pc[:, :2] / np.maximum(z[:, None], 1e-6)) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    return uv, z


def openpose_keypoints(body25_world: np.ndarray, scene_caster: RayCaster, cam2world: np.ndarray,
                       K: np.ndarray, rng, noise: float, back_view: bool) -> tuple[np.ndarray, np.ndarray]:
    """(25, 3) float32 (x, y, confidence) colour pixels, and (25,) bool occluded-by-scene."""
    uv, z = project(body25_world, cam2world, K)
    visible = scene_caster.visible(body25_world, cam2world[:3, 3], eps=0.03)
    w, h = COLOR_SIZE
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h) & (z > 0.1)
    occluded = ~visible
    kp = np.zeros((25, 3), np.float32)
    if noise <= 0:
        kp[:, :2] = uv
        kp[:, 2] = np.where(inside, np.where(occluded, 0.3, 0.9), 0.0)
        kp[~inside] = 0
        return kp, occluded
    sigma = np.where(occluded, 15.0, 4.0) * noise
    kp[:, :2] = uv + rng.normal(0, 1, (25, 2)) * sigma[:, None]
    kp[:, 2] = np.where(occluded, rng.uniform(0.05, 0.45, 25), rng.uniform(0.55, 0.95, 25))
    drop = (~inside) | (occluded & (rng.random(25) < 0.4 * min(noise, 1.5)))
    kp[drop] = 0.0
    p_swap = (0.25 if back_view else 0.03) * min(noise, 1.5)
    if rng.random() < p_swap:
        kp = kp[BODY25_MIRROR]
    return kp, occluded


def openpose_json(kp: np.ndarray) -> dict:
    """An OpenPose output file with one person (or none when every confidence is 0)."""
    if not np.any(kp[:, 2] > 0):
        return {"version": 1.3, "people": []}
    return {"version": 1.3, "people": [{
        "person_id": [-1], "pose_keypoints_2d": [float(x) for x in kp.reshape(-1)],
        "face_keypoints_2d": [], "hand_left_keypoints_2d": [], "hand_right_keypoints_2d": [],
        "pose_keypoints_3d": [], "face_keypoints_3d": [], "hand_left_keypoints_3d": [], "hand_right_keypoints_3d": [],
    }]}


def visible_ratio(body_v: np.ndarray, body_f: np.ndarray, scene_v: np.ndarray, scene_f: np.ndarray,
                  camera_world: np.ndarray, depth_in_view) -> float:
    """See the module docstring. ``depth_in_view(points) -> (N,) bool`` says whether points fall
    inside the depth image."""
    body_only = RayCaster(body_v, body_f)
    self_visible = body_only.visible(body_v, camera_world, eps=0.01) & depth_in_view(body_v)
    if not self_visible.any():
        return 0.0
    scene = RayCaster(scene_v, scene_f)
    still = scene.visible(body_v[self_visible], camera_world, eps=0.01)
    return float(still.mean())
