"""Reading PROX's Kinect calibration: ``calibration/Color.json`` and ``calibration/IR.json``.

Each file holds ``camera_mtx`` (3x3), ``k`` (5 OpenCV distortion coefficients),
``view_mtx`` (3x4, common Kinect frame -> that camera, metres) and, for the colour camera,
``R`` (Rodrigues 3-vector, or a 3x3 matrix) and ``T`` (3,) used by ``cv2.projectPoints``;
``f`` (2,) and ``c`` (2,) repeat the focal lengths and centre. Both are already expressed
in the mirrored image frame.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputFileError
from .types import COLOR_SIZE, DEPTH_SIZE, CameraIntrinsics, Calibration

_REQUIRED_IR = ("camera_mtx", "k", "view_mtx")
_REQUIRED_COLOR = ("camera_mtx", "k", "view_mtx", "R", "T")


def read_json(path: Path):
    """Load a JSON file; a missing or malformed file raises ``InputFileError`` naming it."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "file not found")
    try:
        with open(path, "r", encoding="utf-8") as f:
            return json.load(f)
    except json.JSONDecodeError as e:
        raise InputFileError(path, f"malformed JSON ({e.msg} at line {e.lineno}, column {e.colno})") from e
    except (OSError, UnicodeDecodeError) as e:
        raise InputFileError(path, f"cannot read ({e})") from e


def _array(cam: dict, key: str, shape: tuple[int, ...], path: Path) -> np.ndarray:
    """``cam[key]`` as a float64 array of ``shape`` (nested or flat lists of the right
    size are accepted); otherwise ``InputFileError``."""
    try:
        arr = np.asarray(cam[key], dtype=np.float64)
    except KeyError:
        raise InputFileError(path, f"missing key '{key}'") from None
    except (TypeError, ValueError):
        raise InputFileError(path, f"key '{key}' is not a numeric array") from None
    if arr.size != int(np.prod(shape)):
        raise InputFileError(path, f"key '{key}' has shape {arr.shape}, expected {shape}")
    arr = arr.reshape(shape)
    if not np.all(np.isfinite(arr)):
        raise InputFileError(path, f"key '{key}' has non-finite values")
    return arr


def _rvec(cam: dict, path: Path) -> np.ndarray:
    """Colour ``R`` as a (3,) Rodrigues vector; a 3x3 rotation matrix is converted."""
    try:
        raw = np.asarray(cam["R"], dtype=np.float64)
    except KeyError:
        raise InputFileError(path, "missing key 'R'") from None
    except (TypeError, ValueError):
        raise InputFileError(path, "key 'R' is not a numeric array") from None
    if raw.size == 3:
        return _array(cam, "R", (3,), path)
    if raw.size == 9:
        rvec, _ = cv2.Rodrigues(_array(cam, "R", (3, 3), path))
        return rvec.reshape(3)
    raise InputFileError(path, f"key 'R' has shape {raw.shape}, expected (3,) Rodrigues vector or (3, 3)")


def _check_camera(cam, path: Path, required: tuple[str, ...]) -> None:
    if not isinstance(cam, dict):
        raise InputFileError(path, f"expected a JSON object, got {type(cam).__name__}")
    missing = [k for k in required if k not in cam]
    if missing:
        raise InputFileError(path, f"missing key(s) {missing}")
    _array(cam, "camera_mtx", (3, 3), path)
    _array(cam, "k", (5,), path)
    _array(cam, "view_mtx", (3, 4), path)
    for key in ("f", "c"):
        if key in cam:
            _array(cam, key, (2,), path)


def _intrinsics(cam: dict, path: Path, size: tuple[int, int]) -> CameraIntrinsics:
    K = _array(cam, "camera_mtx", (3, 3), path)
    dist = _array(cam, "k", (5,), path)
    return CameraIntrinsics.from_matrix(K, dist, width=size[0], height=size[1])


def load_calibration(folder) -> Calibration:
    """Read ``<folder>/Color.json`` and ``<folder>/IR.json``.

    Raises ``InputFileError`` naming the file when one is missing, malformed or has arrays
    of the wrong shape.
    """
    folder = Path(folder)
    color_path, ir_path = folder / "Color.json", folder / "IR.json"
    color, ir = read_json(color_path), read_json(ir_path)
    _check_camera(color, color_path, _REQUIRED_COLOR)
    _check_camera(ir, ir_path, _REQUIRED_IR)
    return Calibration(
        color=color,
        ir=ir,
        color_intrinsics=_intrinsics(color, color_path, COLOR_SIZE),
        ir_intrinsics=_intrinsics(ir, ir_path, DEPTH_SIZE),
        color_view=_array(color, "view_mtx", (3, 4), color_path),
        ir_view=_array(ir, "view_mtx", (3, 4), ir_path),
        color_rvec=_rvec(color, color_path),
        color_tvec=_array(color, "T", (3,), color_path),
        path=folder,
    )
