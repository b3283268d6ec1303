"""The built-in person detector: MediaPipe's pose landmarker (legacy ``mp.solutions.pose`` API,
whose "full" landmark model and person segmentation ship inside the mediapipe wheel, so it runs
offline) mapped onto OpenPose BODY_25.

MediaPipe's 33 landmarks -> BODY_25: nose, eyes, ears, shoulders, elbows, wrists, hips, knees,
ankles, heels and big toes (``foot_index``) directly; neck = mean of the shoulders and mid-hip =
mean of the hips (confidence: the lower of the two); the small toes have no MediaPipe
counterpart and stay (0, 0, 0). Confidence = MediaPipe's per-landmark visibility; a landmark
outside the image gets 0. Left and right are the person's own, as in OpenPose.
"""
from __future__ import annotations

import os

import numpy as np

from ..errors import ParameterError
from .detector import Detection

# BODY_25 index -> MediaPipe pose landmark index
_DIRECT = {0: 0, 2: 12, 3: 14, 4: 16, 5: 11, 6: 13, 7: 15, 9: 24, 10: 26, 11: 28, 12: 23, 13: 25, 14: 27,
           15: 5, 16: 2, 17: 8, 18: 7, 19: 31, 21: 29, 22: 32, 24: 30}
_PAIRS = {1: (11, 12), 8: (23, 24)}  # neck, mid-hip
MASK_THRESHOLD = 0.5  # MediaPipe's segmentation is a per-pixel probability


def landmarks_to_body25(xy: np.ndarray, visibility: np.ndarray, width: int, height: int) -> np.ndarray:
    """(33, 2) pixel positions and (33,) visibilities -> (25, 3) float32 BODY_25 (x, y, conf)."""
    out = np.zeros((25, 3), np.float32)
    inside = (xy[:, 0] >= 0) & (xy[:, 0] < width) & (xy[:, 1] >= 0) & (xy[:, 1] < height)
    conf = np.where(inside, np.clip(visibility, 0.0, 1.0), 0.0)
    for b, m in _DIRECT.items():
        out[b] = (xy[m, 0], xy[m, 1], conf[m])
    for b, (i, j) in _PAIRS.items():
        c = min(conf[i], conf[j])
        out[b] = ((xy[i, 0] + xy[j, 0]) / 2, (xy[i, 1] + xy[j, 1]) / 2, c)
    out[out[:, 2] <= 0] = 0.0
    return out


class MediaPipePose:
    """``detect(rgb)``: one person per image (MediaPipe's pose finds the most prominent one)."""

    name = "mediapipe"

    def __init__(self, model_complexity: int = 1, min_detection_confidence: float = 0.5):
        # mediapipe's package imports matplotlib.pyplot; inside Blender's UI an interactive backend
        # (Tk, macOS) must not start, and nothing here draws, so the file-only backend is chosen
        # unless the user chose one
        os.environ.setdefault("MPLBACKEND", "Agg")
        try:
            import mediapipe as mp
        except ImportError as e:
            raise ParameterError(f"the mediapipe detector needs the mediapipe package ({e}); install it with "
                                 "`pip install --no-deps -r requirements-detector.txt`") from e
        # static_image_mode: every frame is detected on its own (no tracking state between frames),
        # so a frame's result does not depend on which frames came before it
        self._pose = mp.solutions.pose.Pose(static_image_mode=True, model_complexity=model_complexity,
                                            enable_segmentation=True,
                                            min_detection_confidence=min_detection_confidence)

    def detect(self, rgb: np.ndarray) -> Detection | None:
        rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
        h, w = rgb.shape[:2]
        result = self._pose.process(rgb)
        if result.pose_landmarks is None:
            return None
        lm = result.pose_landmarks.landmark
        xy = np.array([[p.x * w, p.y * h] for p in lm], np.float64)
        vis = np.array([p.visibility for p in lm], np.float64)
        kp = landmarks_to_body25(xy, vis, w, h)
        if result.segmentation_mask is None:
            return None
        mask = np.asarray(result.segmentation_mask) > MASK_THRESHOLD
        if not mask.any():
            return None
        return Detection(kp, mask, float(vis[[0, 11, 12, 23, 24]].mean()))

    def close(self) -> None:
        self._pose.close()
