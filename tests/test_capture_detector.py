"""The built-in person detector (MediaPipe pose -> BODY_25) on a real photograph: scikit-image's
``astronaut`` (512x512, Eileen Collins in her orange suit, seen from the waist up)."""
from __future__ import annotations

import numpy as np
import pytest

from core.capture.detector import BODY25_NAMES, mask_png, openpose_doc
from core.capture.mediapipe_pose import landmarks_to_body25

# Positions marked by hand on the photograph (x = column, y = row, pixels), and how far the
# detector may be from them: the nose is a point; a shoulder or an elbow inside the bulky suit
# is only known to a few centimetres (about 20-30 px here). Her left elbow is behind the helmet.
MARKED = {"Nose": ((222, 127), 15), "RShoulder": ((95, 250), 35), "LShoulder": ((320, 265), 35),
          "RElbow": ((50, 420), 40)}


def test_mediapipe_finds_nose_shoulders_and_elbow_on_a_photograph():
    data = pytest.importorskip("skimage.data")
    from core.capture.mediapipe_pose import MediaPipePose

    img = data.astronaut()
    det = MediaPipePose().detect(img)
    assert det is not None
    for name, ((x, y), tol) in MARKED.items():
        kx, ky, conf = det.keypoints[BODY25_NAMES.index(name)]
        assert conf > 0.5, f"{name}: confidence {conf:.2f}"
        assert np.hypot(kx - x, ky - y) < tol, f"{name} at ({kx:.0f}, {ky:.0f}), marked at ({x}, {y})"
    # the person's own left is on the image's right (she faces the camera)
    assert det.keypoints[5, 0] > det.keypoints[2, 0]
    # the mask holds her face and suit, not the flag in the top-left corner nor the grey wall top right
    assert det.mask[127, 222] and det.mask[330, 170]
    assert not det.mask[20, 20] and not det.mask[30, 480]
    assert 0.25 < det.mask.mean() < 0.6


def test_body25_mapping():
    xy = np.stack([np.arange(33) * 10.0, np.arange(33) * 5.0], 1)
    vis = np.full(33, 0.8)
    vis[12] = 0.4  # right shoulder less sure
    xy[31] = (-5.0, 10.0)  # left foot index outside the image
    kp = landmarks_to_body25(xy, vis, 400, 300)
    assert kp[0].tolist() == pytest.approx([0.0, 0.0, 0.8])  # nose
    # neck = mean of the shoulders (11, 12), at the lower confidence
    assert kp[1].tolist() == pytest.approx([115.0, 57.5, 0.4])
    assert kp[2, :2].tolist() == pytest.approx(xy[12].tolist()) and kp[5, :2].tolist() == pytest.approx(xy[11].tolist())
    assert kp[8].tolist() == pytest.approx([235.0, 117.5, 0.8])  # mid-hip from hips 23, 24
    assert kp[19].tolist() == [0.0, 0.0, 0.0]  # LBigToe was outside the image
    assert kp[20].tolist() == [0.0, 0.0, 0.0] and kp[23].tolist() == [0.0, 0.0, 0.0]  # small toes: no counterpart
    doc = openpose_doc(kp)
    assert len(doc["people"]) == 1 and len(doc["people"][0]["pose_keypoints_2d"]) == 75
    assert openpose_doc(None)["people"] == []
    m = np.zeros((3, 4), bool)
    m[1, 2] = True
    assert mask_png(m).tolist() == [[255] * 4, [255, 255, 0, 255], [255] * 4]
