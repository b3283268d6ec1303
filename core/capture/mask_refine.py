"""The detector's person mask cut down to what the depth says is the person.

A segmentation network paints the person through whatever hides them (a table in front of the
legs, a chair back) and bleeds a few pixels around them; the body scan would then hold
furniture. Here the depth pixels on the mask are split at depth edges into smooth pieces, and
only the pieces that hold one of the confident keypoints are kept; a piece held only by a knee,
an elbow, an eye or an ear must also end at depth edges rather than go on smoothly past the mask's border. So the
table top in front of the lap goes (a step in depth from the body, and the table goes on past
the mask, though the occluded knee is painted on it), the shins seen below it stay (they hold
the ankles, and the floor behind them is a step away except where the feet stand).

Frames: the depth image and the colour image of the written (distortion-free) cameras.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..data.types import CameraIntrinsics
from .detector import Detection
from .room import depth_points, dilate_mask

EDGE_M = 0.04  # a step between neighbouring depth pixels larger than this (plus EDGE_REL * z) is an edge
EDGE_REL = 0.02
SEED_CONF = 0.3  # keypoints at least this confident seed the person's pieces
SEED_RADIUS_PX = 12  # colour pixels around a keypoint that count as on it
LIMB_MAX_CONTINUATION = 0.5  # a limb's piece whose depth goes on smoothly off the mask on more of its edge is furniture
# BODY_25 nose, neck, shoulders, hips, wrists, ankles and feet: their pieces are always kept. The
# knees, elbows, eyes and ears are the ones a detector puts on what hides them (a knee behind a
# table lands on the table top; an ear on the wall beside the head), so theirs are tested.
ALWAYS_KEPT = (0, 1, 2, 4, 5, 7, 8, 9, 11, 12, 14, 19, 20, 21, 22, 23, 24)
SPLAT_PX = 4  # colour pixels each kept depth pixel covers, about the depth-to-colour pixel ratio


def _project(depth_m: np.ndarray, depth_cam: CameraIntrinsics, depth_to_color: np.ndarray, color_cam: CameraIntrinsics):
    """(u, v) int64 colour pixel of every depth pixel (flat, row-major) and a (N,) bool of those in view."""
    p = depth_points(depth_m, depth_cam).reshape(-1, 3) @ depth_to_color[:3, :3].T + depth_to_color[:3, 3]
    z = np.where(p[:, 2] > 1e-3, p[:, 2], np.inf)
    u = np.round(p[:, 0] / z * color_cam.fx + color_cam.cx)
    v = np.round(p[:, 1] / z * color_cam.fy + color_cam.cy)
    ok = (depth_m.reshape(-1) > 0) & np.isfinite(z) & (u >= 0) & (u < color_cam.width) & (v >= 0) & (v < color_cam.height)
    u = np.where(ok, u, 0).astype(np.int64)
    v = np.where(ok, v, 0).astype(np.int64)
    return u, v, ok


def _continues_off_mask(piece: np.ndarray, z: np.ndarray, limit: np.ndarray, on_mask: np.ndarray) -> float:
    """The fraction of the off-mask depth pixels around ``piece`` ((H, W) bool) whose depth goes on
    smoothly from the piece's: near 1 for furniture the mask was painted over (the table top goes
    on past the mask's edge), low for a body part (the background behind it is a step away; only
    where a foot stands on the floor does the depth go on)."""
    # 3 to 8 depth pixels out: past the few pixels by which a segmentation mask misses a limb's edge
    p8 = piece.astype(np.uint8)
    ring = (cv2.dilate(p8, np.ones((17, 17), np.uint8)) > 0) & ~(cv2.dilate(p8, np.ones((7, 7), np.uint8)) > 0)
    ring &= ~on_mask & (z > 0)
    if not ring.any():
        return 0.0
    zp = np.where(piece, z, 0.0).astype(np.float32)
    ksize = (19, 19)
    total = cv2.boxFilter(zp, -1, ksize, normalize=False)
    count = cv2.boxFilter(piece.astype(np.float32), -1, ksize, normalize=False)
    near = total[ring] / np.maximum(count[ring], 1e-6)
    return float(np.mean(np.abs(z[ring] - near) < 2 * limit[ring]))


def refine_mask(det: Detection, depth_m: np.ndarray, depth_cam: CameraIntrinsics, depth_to_color: np.ndarray,
                color_cam: CameraIntrinsics) -> np.ndarray:
    """(H', W') bool colour mask: ``det.mask`` where the depth belongs to a smooth piece that holds
    a confident keypoint. Falls back to ``det.mask`` when no keypoint lands on the depth."""
    h, w = depth_m.shape
    u, v, ok = _project(depth_m, depth_cam, depth_to_color, color_cam)
    on_mask = np.zeros(h * w, bool)
    on_mask[ok] = det.mask[v[ok], u[ok]]
    # cut the depth at edges: a pixel is joined to its right / lower neighbour only when close in depth
    z = depth_m.astype(np.float64)
    limit = EDGE_M + EDGE_REL * z
    smooth = np.ones((h, w), bool)
    for axis in (0, 1):
        step = np.abs(np.diff(z, axis=axis)) > np.delete(limit, 0, axis=axis)
        if axis == 0:
            smooth[1:] &= ~step
            smooth[:-1] &= ~step
        else:
            smooth[:, 1:] &= ~step
            smooth[:, :-1] &= ~step
    region = (on_mask.reshape(h, w) & smooth).astype(np.uint8)
    n, labels = cv2.connectedComponents(region, connectivity=4)
    flat = labels.reshape(-1)
    keep_labels: set[int] = set()
    for i, (x, y, c) in enumerate(det.keypoints):
        if c < SEED_CONF:
            continue
        # depth pixels landing within SEED_RADIUS_PX colour pixels of the keypoint
        hit = ok & (flat > 0) & ((u - x) ** 2 + (v - y) ** 2 <= SEED_RADIUS_PX ** 2)
        for lab in np.unique(flat[hit]):
            if i in ALWAYS_KEPT:
                keep_labels.add(int(lab))
                continue
            if int(lab) not in keep_labels and _continues_off_mask(labels == lab, z, limit, on_mask.reshape(h, w)) \
                    < LIMB_MAX_CONTINUATION:
                keep_labels.add(int(lab))
    if not keep_labels:
        return det.mask
    kept = np.isin(flat, sorted(keep_labels)) & ok
    # edge pixels of the person (cut off above) rejoin when they touch a kept piece
    kept_img = cv2.dilate(kept.reshape(h, w).astype(np.uint8), np.ones((3, 3), np.uint8)).reshape(-1) > 0
    kept = kept_img & on_mask & ok
    splat = np.zeros((color_cam.height, color_cam.width), bool)
    splat[v[kept], u[kept]] = True
    return det.mask & dilate_mask(splat, SPLAT_PX)
