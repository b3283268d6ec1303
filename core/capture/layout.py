"""Reading a plain capture folder: ``color/``, ``depth/`` and ``intrinsics.json``.

::

    <src>/intrinsics.json          the cameras (see ``read_intrinsics``)
    <src>/color/*.jpg | *.png      8-bit colour frames, all of the colour camera's size
    <src>/depth/*.png | *.npy | *.exr
                                   uint16 PNG (value * depth_scale = metres), or float metres in a
                                   .npy or an OpenEXR file (its only channel, else Z, Y, R or
                                   depth); 0 (or NaN / inf in the float formats) = no reading

Frames pair by file stem when colour and depth have the same stems, else by sorted order when
their counts agree; any other mismatch is an error naming both folders. Camera frames follow
OpenCV (x right, y down, z forward), metres. Nothing here is mirrored.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..data.calibration import read_json
from ..data.types import CameraIntrinsics
from ..errors import InputFileError

COLOR_EXTS = (".jpg", ".jpeg", ".png")
DEPTH_EXTS = (".png", ".npy", ".exr")
# OpenCV's distortion models by coefficient count: (k1, k2, p1, p2[, k3]), the rational model
# (+ k4, k5, k6: Azure Kinect's Brown-Conrady), thin prism (+ s1..s4) and tilted (+ tx, ty)
DIST_COUNTS = (4, 5, 8, 12, 14)
EXR_DEPTH_CHANNELS = ("Z", "Y", "R", "RGB", "RGBA", "depth", "Depth", "depth.Z", "V")
MAX_FRAME_BYTES = 256 * 1024 * 1024  # a 4K float32 depth .npy is ~33 MB


def scaled_to(cam: CameraIntrinsics, width: int, height: int) -> CameraIntrinsics:
    """The same camera at another resolution of the same field of view (pixel centres kept)."""
    sx, sy = width / cam.width, height / cam.height
    return CameraIntrinsics(cam.fx * sx, cam.fy * sy, (cam.cx + 0.5) * sx - 0.5, (cam.cy + 0.5) * sy - 0.5,
                            int(width), int(height), cam.dist.copy())


@dataclass
class CaptureIntrinsics:
    """``intrinsics.json``: color, depth (None: depth is registered to colour, i.e. has the
    colour camera's intrinsics at the depth image's own size), depth_to_color (4, 4) float64
    (depth camera frame -> colour camera frame, metres; identity when registered),
    depth_scale (metres per PNG unit; None when not given), path."""

    color: CameraIntrinsics
    depth: CameraIntrinsics | None
    depth_to_color: np.ndarray
    depth_scale: float | None
    path: Path


def _number(obj: dict, key: str, path: Path, where: str, positive: bool = False) -> float:
    if key not in obj:
        raise InputFileError(path, f"missing key '{where}{key}'")
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise InputFileError(path, f"key '{where}{key}' must be a finite number, got {v!r}")
    if positive and v <= 0:
        raise InputFileError(path, f"key '{where}{key}' must be positive, got {v!r}")
    return float(v)


def _pinhole(obj, path: Path, where: str) -> CameraIntrinsics:
    if not isinstance(obj, dict):
        raise InputFileError(path, f"key '{where[:-1]}' must be an object with fx, fy, cx, cy, width, height")
    fx, fy = _number(obj, "fx", path, where, True), _number(obj, "fy", path, where, True)
    cx, cy = _number(obj, "cx", path, where), _number(obj, "cy", path, where)
    w, h = _number(obj, "width", path, where, True), _number(obj, "height", path, where, True)
    if w != int(w) or h != int(h):
        raise InputFileError(path, f"keys '{where}width' and '{where}height' must be whole pixels")
    raw = obj.get("distortion", [0.0] * 5)
    try:
        dist = np.asarray(raw, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputFileError(path, f"key '{where}distortion' is not a list of numbers") from None
    if dist.size not in (0, *DIST_COUNTS) or not np.all(np.isfinite(dist)):
        raise InputFileError(path, f"key '{where}distortion' must be 4, 5, 8, 12 or 14 finite numbers in OpenCV's "
                                   f"order (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, tx, ty]]]]), got {raw!r}")
    if dist.size < 5:
        dist = np.concatenate([dist, np.zeros(5 - dist.size)])
    return CameraIntrinsics(fx, fy, cx, cy, int(w), int(h), dist)


def read_intrinsics(path) -> CaptureIntrinsics:
    """Parse ``intrinsics.json``::

        {"color": {"fx": .., "fy": .., "cx": .., "cy": .., "width": .., "height": ..,
                   "distortion": [k1, k2, p1, p2, k3]},   OpenCV's order; 4, 5, 8, 12 or 14 numbers
         "depth": {...same keys...},          optional: omit when depth is registered to colour
         "depth_to_color": [[4x4]],           optional (needs "depth"): depth camera -> colour camera, metres
         "depth_scale": 0.001}                metres per unit of a uint16 depth PNG (not needed for .npy / .exr)

    ``InputFileError`` naming the file and the key on anything missing or malformed.
    """
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "file not found (a capture needs intrinsics.json: the colour camera's "
                                   "fx, fy, cx, cy, width, height; see docs/capture.md)")
    data = read_json(path)
    if not isinstance(data, dict):
        raise InputFileError(path, "expected a JSON object with key 'color'")
    unknown = set(data) - {"color", "depth", "depth_to_color", "depth_scale", "comment"}
    if unknown:
        raise InputFileError(path, f"unknown key(s) {sorted(unknown)} (known: color, depth, depth_to_color, depth_scale)")
    if "color" not in data:
        raise InputFileError(path, "missing key 'color'")
    color = _pinhole(data["color"], path, "color.")
    depth = _pinhole(data["depth"], path, "depth.") if data.get("depth") is not None else None
    T = np.eye(4)
    if data.get("depth_to_color") is not None:
        if depth is None:
            raise InputFileError(path, "key 'depth_to_color' needs key 'depth' (the depth camera's intrinsics)")
        try:
            T = np.asarray(data["depth_to_color"], dtype=np.float64)
        except (TypeError, ValueError):
            raise InputFileError(path, "key 'depth_to_color' is not a 4x4 numeric array") from None
        if T.shape != (4, 4) or not np.all(np.isfinite(T)) or not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6):
            raise InputFileError(path, "key 'depth_to_color' must be a finite 4x4 matrix with last row [0, 0, 0, 1]")
        R = T[:3, :3]
        if abs(np.linalg.det(R) - 1) > 1e-2 or np.abs(R.T @ R - np.eye(3)).max() > 1e-2:
            raise InputFileError(path, "key 'depth_to_color': its 3x3 part is not a rotation")
    scale = None
    if data.get("depth_scale") is not None:
        scale = _number(data, "depth_scale", path, "", positive=True)
    return CaptureIntrinsics(color, depth, T, scale, path)


def _listing(folder: Path, exts: tuple[str, ...]) -> dict[str, Path]:
    if not folder.is_dir():
        raise InputFileError(folder, "missing folder (a capture needs color/, depth/ and intrinsics.json)")
    found: dict[str, Path] = {}
    for p in sorted(folder.iterdir()):
        if p.name.startswith(".") or p.suffix.lower() not in exts or not p.is_file():
            continue
        if p.stem in found:
            raise InputFileError(p, f"two files for frame '{p.stem}' ({found[p.stem].name} and {p.name})")
        found[p.stem] = p
    if not found:
        raise InputFileError(folder, f"no frames (expected {' / '.join('*' + e for e in exts)} files)")
    return found


def pair_frames(src) -> list[tuple[Path, Path]]:
    """(colour file, depth file) per frame, in order. Pairs by stem when both folders have the
    same stems, else by sorted order when the counts agree; ``InputFileError`` otherwise."""
    src = Path(src)
    color = _listing(src / "color", COLOR_EXTS)
    depth = _listing(src / "depth", DEPTH_EXTS)
    if set(color) == set(depth):
        return [(color[s], depth[s]) for s in sorted(color)]
    if len(color) != len(depth):
        raise InputFileError(src, f"color/ has {len(color)} frames and depth/ has {len(depth)}: "
                                  "every colour frame needs its depth frame")
    return list(zip((color[s] for s in sorted(color)), (depth[s] for s in sorted(depth))))


def _bytes_limit(path: Path) -> None:
    try:
        n = path.stat().st_size
    except OSError as e:
        raise InputFileError(path, f"cannot read ({e})") from e
    if n > MAX_FRAME_BYTES:
        raise InputFileError(path, f"{n} bytes, too large for a frame")


def _bytes(path: Path) -> np.ndarray:
    _bytes_limit(path)
    try:
        return np.fromfile(str(path), dtype=np.uint8)
    except OSError as e:
        raise InputFileError(path, f"cannot read ({e})") from e


def read_color(path, cam: CameraIntrinsics) -> np.ndarray:
    """A colour frame -> (H, W, 3) uint8 RGB of the colour camera's size; errors name the file."""
    path = Path(path)
    img = cv2.imdecode(_bytes(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputFileError(path, "cannot decode the colour image")
    if img.shape[:2] != (cam.height, cam.width):
        raise InputFileError(path, f"colour image is {img.shape[1]}x{img.shape[0]}, intrinsics.json says "
                                   f"{cam.width}x{cam.height}")
    return np.ascontiguousarray(img[:, :, ::-1])


def _read_npy(path: Path) -> np.ndarray:
    _bytes_limit(path)
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise InputFileError(path, f"cannot read the depth array ({e})") from e


def _read_exr(path: Path) -> np.ndarray:
    """The depth channel of an OpenEXR file (the official ``OpenEXR`` bindings: OpenCV's EXR codec
    is off unless an environment variable is set before it loads)."""
    _bytes_limit(path)
    try:
        import OpenEXR
    except ImportError as e:
        raise InputFileError(path, f"reading EXR depth needs the openexr package ({e}): pip install -r "
                                   "requirements.txt") from e
    try:
        with OpenEXR.File(str(path)) as f:
            channels = f.channels()
            names = sorted(channels)
            name = names[0] if len(names) == 1 else next((c for c in EXR_DEPTH_CHANNELS if c in channels), None)
            if name is None:
                raise InputFileError(path, f"EXR depth has channels {names}; expected one channel or one named "
                                           f"{', '.join(EXR_DEPTH_CHANNELS)}")
            pixels = np.asarray(channels[name].pixels)
            # OpenEXR joins R, G, B (and A) into one "RGB"/"RGBA" channel: depth is its R
            return pixels[..., 0] if pixels.ndim == 3 and name in ("RGB", "RGBA") else pixels
    except InputFileError:
        raise
    except Exception as e:  # OpenEXR raises RuntimeError / OSError on damaged files
        raise InputFileError(path, f"cannot read the EXR depth ({e})") from e


def read_depth(path, size: tuple[int, int] | None, depth_scale: float | None) -> np.ndarray:
    """A depth frame -> (H, W) float32 metres, 0 where there is no reading.

    ``size``: (width, height) it must have (None: any). A PNG must be single-channel uint16 and
    needs ``depth_scale`` (metres per unit); a ``.npy`` holds float metres (read without pickle),
    an ``.exr`` float metres in its only channel or in the first of ``EXR_DEPTH_CHANNELS``."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".npy", ".exr"):
        arr = _read_npy(path) if suffix == ".npy" else _read_exr(path)
        if arr.ndim != 2 or arr.dtype.kind != "f":
            raise InputFileError(path, f"depth {suffix} must be a 2D float array of metres, got {arr.dtype} {arr.shape}")
        depth = np.where(np.isfinite(arr) & (arr > 0), arr, 0).astype(np.float32)
    else:
        raw = cv2.imdecode(_bytes(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise InputFileError(path, "cannot decode the depth image")
        if raw.ndim != 2 or raw.dtype != np.uint16:
            chans = 1 if raw.ndim == 2 else raw.shape[2]
            raise InputFileError(path, f"depth PNG must be single-channel 16-bit, got {chans} channel(s) of {raw.dtype}")
        if depth_scale is None:
            raise InputFileError(path, "a depth PNG needs 'depth_scale' (metres per unit) in intrinsics.json")
        depth = (raw.astype(np.float64) * depth_scale).astype(np.float32)
    if size is not None and depth.shape != (size[1], size[0]):
        raise InputFileError(path, f"depth image is {depth.shape[1]}x{depth.shape[0]}, expected {size[0]}x{size[1]}")
    return depth
