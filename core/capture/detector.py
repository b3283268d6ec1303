"""The person detector behind one small interface: an RGB image in, BODY_25 keypoints and a
person mask out (or None: nobody found).

A detector is any object with ``name`` (str) and ``detect(rgb) -> Detection | None``; the
importer never looks further. ``mediapipe_pose.MediaPipePose`` is the built-in one
(``choose_detector.load_detector("mediapipe")``). The importer hands ``detect`` the colour image exactly as it
is written (undistorted, 1920x1080), so a detection is in the written frame's pixels.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

BODY25_NAMES = ("Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "MidHip",
                "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar",
                "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel")


@dataclass
class Detection:
    """keypoints: (25, 3) float32 OpenPose BODY_25 (x = column, y = row, confidence in [0, 1];
    0 where the detector has no such point), pixels of the image given to ``detect``.
    mask: (H, W) bool, True on the person. score: the detector's overall confidence in [0, 1]."""

    keypoints: np.ndarray
    mask: np.ndarray
    score: float


class PersonDetector(Protocol):
    name: str

    def detect(self, rgb: np.ndarray) -> Detection | None:
        """(H, W, 3) uint8 RGB -> the most prominent person, or None when there is none."""
        ...


def openpose_doc(keypoints: np.ndarray | None) -> dict:
    """An OpenPose JSON document with one person (or none when ``keypoints`` is None)."""
    people = []
    if keypoints is not None:
        kp = np.asarray(keypoints, dtype=np.float64).reshape(25, 3)
        people.append({"person_id": [-1], "pose_keypoints_2d": [round(float(v), 3) for v in kp.ravel()],
                       "face_keypoints_2d": [], "hand_left_keypoints_2d": [], "hand_right_keypoints_2d": []})
    return {"version": 1.3, "people": people}


def mask_png(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool person mask -> BodyIndexColor values (uint8: 0 on the body, 255 elsewhere),
    unmirrored; the writer flips it like every PROX image."""
    return np.where(np.asarray(mask, dtype=bool), 0, 255).astype(np.uint8)
