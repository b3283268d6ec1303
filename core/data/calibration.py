"""Reading PROX's Kinect calibration: ``calibration/Color.json`` and ``calibration/IR.json``.

Each file holds ``camera_mtx`` (3x3), ``k`` (5 OpenCV distortion coefficients),
``view_mtx`` (3x4, common Kinect frame -> that camera, metres) and, for the colour camera,
``R`` (Rodrigues 3-vector, or a 3x3 matrix) and ``T`` (3,) used by ``cv2.projectPoints``;
``f`` (2,) and ``c`` (2,) repeat the focal lengths and centre. Both are already expressed
in the mirrored image frame.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputFileError
from .types import COLOR_SIZE, DEPTH_SIZE, CameraIntrinsics, Calibration

_REQUIRED_IR = ("camera_mtx", "k", "view_mtx")
_REQUIRED_COLOR = ("camera_mtx", "k", "view_mtx", "R", "T")


MAX_JSON_BYTES = 64 * 1024 * 1024   # the largest JSON a dataset holds (body segments, keypoints) is well below
MAX_JSON_DEPTH = 32                  # OpenPose / calibration files nest 3 or 4 levels
MAX_JSON_DIGITS = 40                 # digits of an integer (a float's digits are not limited)
_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')


def _json_depth(raw: bytes) -> int:
    """The deepest nesting of ``[`` / ``{`` in a JSON text (strings ignored), without parsing it."""
    b = np.frombuffer(_JSON_STRING.sub(b'""', raw), dtype=np.uint8)
    step = np.isin(b, (ord("["), ord("{"))).astype(np.int64) - np.isin(b, (ord("]"), ord("}")))
    return int(np.cumsum(step).max(initial=0))


def _parse_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_JSON_DIGITS:
        raise ValueError(f"an integer of {len(text.lstrip('-'))} digits (at most {MAX_JSON_DIGITS})")
    return int(text)


def read_json(path: Path, max_bytes: int = MAX_JSON_BYTES, max_depth: int = MAX_JSON_DEPTH):
    """Load a JSON file; a missing, malformed, too large (``max_bytes``), too deeply nested
    (``max_depth`` levels of ``[``/``{``) file, or one with an integer of more than 40 digits,
    raises ``InputFileError`` naming it."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "file not found")
    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise InputFileError(path, f"too large for a JSON file of this kind ({size} bytes, at most {max_bytes})")
        raw = path.read_bytes()
    except OSError as e:
        raise InputFileError(path, f"cannot read ({e})") from e
    depth = _json_depth(raw)
    if depth > max_depth:
        raise InputFileError(path, f"JSON nested {depth} levels deep (at most {max_depth})")
    try:
        return json.loads(raw.decode("utf-8"), parse_int=_parse_int)
    except json.JSONDecodeError as e:
        raise InputFileError(path, f"malformed JSON ({e.msg} at line {e.lineno}, column {e.colno})") from e
    except UnicodeDecodeError as e:
        raise InputFileError(path, f"cannot read ({e})") from e
    except (ValueError, RecursionError) as e:
        raise InputFileError(path, f"malformed JSON ({e})") from e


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
        R = _array(cam, "R", (3, 3), path)
        check_rotation(R, path, "key 'R'")
        rvec, _ = cv2.Rodrigues(R)
        return rvec.reshape(3)
    raise InputFileError(path, f"key 'R' has shape {raw.shape}, expected (3,) Rodrigues vector or (3, 3)")


ROTATION_TOL = 1e-2  # |R^T R - I| and |det R - 1|: loose enough for rounded files, tight enough for a scaled or singular matrix


def check_rotation(R: np.ndarray, path: Path, what: str) -> None:
    """``InputFileError`` naming ``path`` unless the (3, 3) ``R`` is a proper rotation
    (orthonormal, determinant +1, within ``ROTATION_TOL``)."""
    R = np.asarray(R, dtype=np.float64)
    det = float(np.linalg.det(R))
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if not (np.isfinite(det) and abs(det - 1.0) <= ROTATION_TOL and err <= ROTATION_TOL):
        raise InputFileError(path, f"{what} is not a rotation (det {det:.6g}, |R^T R - I| = {err:.3g}); "
                                   "the calibration is broken")


def check_camera_matrix(K: np.ndarray, path: Path, what: str = "camera_mtx") -> None:
    """``InputFileError`` naming ``path`` unless the (3, 3) ``K`` is a pinhole camera matrix with
    positive focal lengths and last row (0, 0, 1) (so it is invertible)."""
    fx, fy = float(K[0, 0]), float(K[1, 1])
    if not (fx > 0 and fy > 0):
        raise InputFileError(path, f"key '{what}' has focal lengths fx={fx:g}, fy={fy:g}; both must be positive")
    if not np.allclose(K[2], [0.0, 0.0, 1.0], atol=1e-6) or not np.allclose([K[1, 0]], [0.0], atol=1e-6):
        raise InputFileError(path, f"key '{what}' is not a camera matrix (expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]])")


def _check_camera(cam, path: Path, required: tuple[str, ...]) -> None:
    if not isinstance(cam, dict):
        raise InputFileError(path, f"expected a JSON object, got {type(cam).__name__}")
    missing = [k for k in required if k not in cam]
    if missing:
        raise InputFileError(path, f"missing key(s) {missing}")
    check_camera_matrix(_array(cam, "camera_mtx", (3, 3), path), path)
    _array(cam, "k", (5,), path)
    check_rotation(_array(cam, "view_mtx", (3, 4), path)[:, :3], path, "the 3x3 part of key 'view_mtx'")
    for key in ("f", "c"):
        if key in cam:
            _array(cam, key, (2,), path)


def _intrinsics(cam: dict, path: Path, size: tuple[int, int]) -> CameraIntrinsics:
    K = _array(cam, "camera_mtx", (3, 3), path)
    dist = _array(cam, "k", (5,), path)
    return CameraIntrinsics.from_matrix(K, dist, width=size[0], height=size[1])


def load_calibration(folder) -> Calibration:
    """Read ``<folder>/Color.json`` and ``<folder>/IR.json``.

    Raises ``InputFileError`` naming the file when one is missing, malformed, has arrays of the
    wrong shape or non-finite values, a camera matrix without positive focal lengths, or a
    ``view_mtx`` (or 3x3 ``R``) whose rotation is not proper (orthonormal, det 1).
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
