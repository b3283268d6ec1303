"""RealSense recordings (``core.capture.realsense``): a ray-cast capture recorded by the RealSense
SDK's own recorder (a software device writing a ROS 2 bag) imports like the folder it came from;
the inverse Brown-Conrady lens model becomes an equivalent forward one; a file the SDK cannot
play is refused naming it. Skipped where the SDK's module does not load (no libusb-1.0)."""
from __future__ import annotations

import numpy as np
import pytest

rs = pytest.importorskip("pyrealsense2", reason="the RealSense SDK's module needs the system's libusb-1.0",
                         exc_type=ImportError)  # present but unloadable (no libusb) skips too

from core.capture.importer import import_capture  # noqa: E402
from core.capture.realsense import forward_from_inverse, realsense_to_plain  # noqa: E402
from core.errors import InputFileError  # noqa: E402
from tests.capture_fixtures import RedDetector, record_realsense, write_plain_capture  # noqa: E402


@pytest.mark.slow  # writes a dataset (a few seconds)
def test_realsense_recording_imports_like_its_folder(tmp_path):
    from tests.test_capture_import import _check_dataset

    cap = write_plain_capture(tmp_path / "cap", frames=2, registered=False)
    bag = record_realsense(cap, tmp_path / "take.db3")
    report = import_capture(bag, tmp_path / "data", RedDetector())
    assert report.frames == ["frame_00001", "frame_00002"]
    _check_dataset(tmp_path / "data", 2)
    assert not list(tmp_path.glob(".data*"))  # the played-back frames are gone


def test_realsense_frames_and_calibration_come_back_exactly(tmp_path):
    import json

    import cv2

    cap = write_plain_capture(tmp_path / "cap", frames=2, registered=False)
    bag = record_realsense(cap, tmp_path / "take.db3")
    assert realsense_to_plain(bag, tmp_path / "plain") == 2
    intr = json.loads((tmp_path / "plain" / "intrinsics.json").read_text())
    src = json.loads((cap.root / "intrinsics.json").read_text())
    for key in ("fx", "fy", "cx", "cy", "width", "height"):
        assert intr["color"][key] == pytest.approx(src["color"][key], abs=1e-4)
        assert intr["depth"][key] == pytest.approx(src["depth"][key], abs=1e-4)
    assert np.allclose(intr["depth_to_color"], src["depth_to_color"], atol=1e-6)
    assert intr["depth_scale"] == pytest.approx(0.001)
    for i in range(2):
        for kind in ("color", "depth"):
            a = cv2.imread(str(cap.root / kind / f"{i:04d}.png"), cv2.IMREAD_UNCHANGED)
            b = cv2.imread(str(tmp_path / "plain" / kind / f"{i:05d}.png"), cv2.IMREAD_UNCHANGED)
            assert a.dtype == b.dtype and np.array_equal(a, b), (kind, i)


def test_inverse_brown_conrady_becomes_the_forward_model():
    """Distorted pixel -> ideal by RealSense's inverse model -> distorted again by OpenCV with the
    fitted forward coefficients: back within a tenth of a pixel over the image."""
    import cv2

    fx, fy, cx, cy, w, h = 640.0, 640.0, 641.3, 362.4, 1280, 720
    inv = [-0.056, 0.068, -0.0006, 0.0008, -0.022]  # a D455-like colour camera
    fwd = forward_from_inverse(inv, fx, fy, cx, cy, w, h)
    u, v = np.meshgrid(np.linspace(0, w - 1, 17), np.linspace(0, h - 1, 11))
    xd, yd = (u.ravel() - cx) / fx, (v.ravel() - cy) / fy
    k1, k2, p1, p2, k3 = inv
    r2 = xd * xd + yd * yd
    f = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    x = xd * f + 2 * p1 * xd * yd + p2 * (r2 + 2 * xd * xd)
    y = yd * f + 2 * p2 * xd * yd + p1 * (r2 + 2 * yd * yd)
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    back, _ = cv2.projectPoints(np.c_[x, y, np.ones_like(x)], np.zeros(3), np.zeros(3), K, fwd)
    assert np.abs(back[:, 0] - np.c_[u.ravel(), v.ravel()]).max() < 0.1


def test_a_file_the_sdk_cannot_play_is_refused_naming_it(tmp_path):
    bad = tmp_path / "broken.bag"
    bad.write_bytes(b"not a bag")
    with pytest.raises(InputFileError, match="broken.bag: the RealSense SDK cannot play it"):
        realsense_to_plain(bad, tmp_path / "plain")
    with pytest.raises(InputFileError, match="broken.bag: the RealSense SDK cannot play it"):
        import_capture(bad, tmp_path / "data", RedDetector())
    assert not (tmp_path / "data").exists() and not list(tmp_path.glob(".data*"))
