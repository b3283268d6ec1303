"""OpenPose-like 2D keypoints from the true body, and the visible ratio.

Keypoints: BODY_25 projected into the colour image (calibrated frame), with detector-like
noise: visible joints get a few pixels of noise and high confidence; joints hidden by the scene
get more noise, low confidence and are often dropped (0, 0, 0); now and then the left and
right sides are swapped (OpenPose's classic failure, more frequent on back views).

``detector_errors`` adds, from a random stream of its own (so the rest of a set does not
change with it), the detector's other failures: one limb pair swapped on its own (the arms or
the legs), and a confident second "person" off the body (a poster, a reflection, a false
detection), written before or after the person in the file.

Visible ratio (docs/method.md, section E): the fraction of the body's *self-visible* vertices
(those the depth camera would see with the scene removed) that it still sees with the scene
present. 1 = nothing hidden by furniture, 0 = fully hidden. It ranges over [0, 1] whatever the
viewpoint, unlike the raw fraction of all vertices (at most about a half, the body's front).
"""
from __future__ import annotations

import numpy as np

from ..body.base import BODY25_MIRROR, BODY25_NAMES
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


# The keypoints a detector exchanges when it swaps one limb pair: the arms below the shoulders,
# the legs below the hips. Written here, not taken from the fit's ``keypoint_labels.LIMBS``: the
# synthetic detector's failures must not follow what the fit assumes about them.
LIMB_SWAPS = {"arms": ("elbow", "wrist"), "legs": ("knee", "ankle", "big_toe", "small_toe", "heel")}


def swap_limb(kp: np.ndarray, limb: str) -> np.ndarray:
    """(25, 3) keypoints with the left and right labels of one limb pair (``LIMB_SWAPS``) exchanged."""
    idx = np.arange(len(BODY25_NAMES))
    for part in LIMB_SWAPS[limb]:
        left, right = BODY25_NAMES.index(f"left_{part}"), BODY25_NAMES.index(f"right_{part}")
        idx[left], idx[right] = right, left
    return kp[idx]


def second_person(layout_px: np.ndarray, avoid_box: np.ndarray, rng, tries: int = 30) -> np.ndarray | None:
    """A confident (0.6-0.95) second detection with the person's own layout ``layout_px`` (25, 2)
    scaled by 0.6-1.1 and moved to a random place of the colour image whose box (grown by 10 %)
    neither leaves the image nor meets ``avoid_box`` (u0, v0, u1, v1); None when no place fits."""
    w, h = COLOR_SIZE
    layout = layout_px - layout_px.mean(0)
    for _ in range(tries):
        pts = layout * rng.uniform(0.6, 1.1) + rng.normal(0, 3.0, layout.shape)
        lo, hi = pts.min(0), pts.max(0)
        grow = 0.1 * (hi - lo)
        size = hi - lo + 2 * grow
        if size[0] >= w or size[1] >= h:
            continue
        at = rng.uniform(-lo + grow, [w, h] - hi - grow)
        box = np.r_[lo + at - grow, hi + at + grow]
        if box[0] > avoid_box[2] or box[2] < avoid_box[0] or box[1] > avoid_box[3] or box[3] < avoid_box[1]:
            kp = np.zeros((25, 3), np.float32)
            kp[:, :2] = pts + at
            kp[:, 2] = rng.uniform(0.6, 0.95, 25)
            return kp
    return None


def detector_errors(kp: np.ndarray, layout_px: np.ndarray, mask: np.ndarray, rng, noise: float,
                    back_view: bool) -> tuple[list[np.ndarray], dict]:
    """The people a detector reports for a frame whose person it detected as ``kp`` (25, 3):
    ``kp`` with one limb pair swapped now and then (3 % of frames, 10 % of back views, times the
    noise), and with probability 0.12 x the noise a confident second person
    (``second_person``) off the box of the person's true keypoints ``layout_px`` (25, 2) and of
    the body ``mask`` (H, W) bool, grown by a fifth. Returns (people, what was done:
    ``{"limb_swap": "" | "arms" | "legs", "second_person": bool}``)."""
    done: dict = {"limb_swap": "", "second_person": False}
    scale = min(noise, 1.5)
    if noise > 0 and rng.random() < (0.10 if back_view else 0.03) * scale:
        limb = str(rng.choice(sorted(LIMB_SWAPS)))
        done["limb_swap"] = limb
        kp = swap_limb(kp, limb)
    people = [kp] if np.any(kp[:, 2] > 0) else []
    if noise > 0 and rng.random() < 0.12 * scale:
        boxes = [np.r_[layout_px.min(0), layout_px.max(0)]]
        vs, us = np.nonzero(mask)
        if len(us):
            boxes.append(np.array([us.min(), vs.min(), us.max(), vs.max()], np.float64))
        b = np.array([min(x[0] for x in boxes), min(x[1] for x in boxes), max(x[2] for x in boxes), max(x[3] for x in boxes)])
        grow = 0.2 * (b[2:] - b[:2])
        other = second_person(layout_px, np.r_[b[:2] - grow, b[2:] + grow], rng)
        if other is not None:
            done["second_person"] = True
            people.insert(int(rng.integers(0, len(people) + 1)), other)
    return people, done


def openpose_json(people) -> dict:
    """An OpenPose output file with ``people``: a list of (25, 3) keypoint arrays (one array: that
    person alone; people whose every confidence is 0 are left out)."""
    if isinstance(people, np.ndarray):
        people = [people]
    return {"version": 1.3, "people": [{
        "person_id": [-1], "pose_keypoints_2d": [float(x) for x in kp.reshape(-1)],
        "face_keypoints_2d": [], "hand_left_keypoints_2d": [], "hand_right_keypoints_2d": [],
        "pose_keypoints_3d": [], "face_keypoints_3d": [], "hand_left_keypoints_3d": [], "hand_right_keypoints_3d": [],
    } for kp in people if np.any(kp[:, 2] > 0)]}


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
