"""Pictures of the detected keypoints: each imported frame's colour image with its BODY_25
skeleton drawn on it, for looking at what the detector found (Blender shows them behind the
camera view, ``fz.import_capture``).

Written as ``keypoints_preview/<rec>/keypoints_<NNNNN>.jpg`` with NNNNN the frame's position in
the recording from 1, which is its Blender frame, so the pictures play as an image sequence.
The images are in the frame the keypoints and the calibration are in (PROX's loaded, mirrored
view), not in the orientation of the stored colour files.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..data.file_bytes import encode_jpg
from ..data.keypoints import BODY25_LIMBS

MIN_CONF = 0.1   # keypoints below this are not drawn
PREVIEW_DIR = "keypoints_preview"


def preview_name(index: int) -> str:
    """The file name of the picture of the recording's ``index``-th frame (from 0)."""
    return f"keypoints_{index + 1:05d}.jpg"


def draw_body25(rgb: np.ndarray, keypoints: np.ndarray, min_conf: float = MIN_CONF) -> np.ndarray:
    """(H, W, 3) uint8 RGB with the BODY_25 ``keypoints`` ((25, 3) pixels + confidence) drawn on
    a copy: limbs as lines, joints as dots, brighter where the confidence is higher."""
    out = np.ascontiguousarray(rgb, dtype=np.uint8).copy()
    kp = np.asarray(keypoints, np.float64).reshape(25, 3)
    ok = np.isfinite(kp).all(1) & (kp[:, 2] >= min_conf)
    scale = max(out.shape[:2]) / 1000.0
    thick, radius = max(1, round(3 * scale)), max(2, round(6 * scale))

    def colour(c: float) -> tuple[int, int, int]:  # low confidence: dark violet; high: yellow
        c = float(np.clip(c, 0.0, 1.0))
        return int(60 + 195 * c), int(20 + 200 * c), int(120 - 80 * c)

    for a, b in BODY25_LIMBS:
        if ok[a] and ok[b]:
            p, q = tuple(int(round(v)) for v in kp[a, :2]), tuple(int(round(v)) for v in kp[b, :2])
            cv2.line(out, p, q, colour(min(kp[a, 2], kp[b, 2])), thick, cv2.LINE_AA)
    for j in np.flatnonzero(ok):
        cv2.circle(out, tuple(int(round(v)) for v in kp[j, :2]), radius, colour(kp[j, 2]), -1, cv2.LINE_AA)
    return out


def preview_jpg(rgb: np.ndarray, keypoints: np.ndarray, quality: int = 85) -> bytes:
    """``draw_body25`` encoded as a JPEG file."""
    return encode_jpg(draw_body25(rgb, keypoints)[:, :, ::-1], quality)
