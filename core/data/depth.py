"""Depth images to body point clouds, following PROX's ``projection_utils.Projection``.

Frames: the IR (depth) camera, the common Kinect frame both ``view_mtx`` start from, and
the colour camera (OpenCV convention, metres). All images here are already mirrored.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..errors import ParameterError
from .types import COLOR_SIZE, Calibration

DEPTH_UNITS_PER_METRE = 8.0 * 1000.0  # PROX: metres = png value / 8 / 1000
MIN_Z_M = 0.01  # PROX's TH: colour-camera points closer than this are dropped
DEFAULT_SCAN_COLOR = (1.00, 0.75, 0.80)  # PROX's default (pink) when no colour image is given


def depth_png_to_metres(raw: np.ndarray) -> np.ndarray:
    """(H, W) uint16 Kinect depth PNG values -> (H, W) float32 metres (value / 8 / 1000).

    0 (no measurement) stays 0. No mirroring here.
    """
    return (np.asarray(raw, dtype=np.float64) / DEPTH_UNITS_PER_METRE).astype(np.float32)


def _cam_arrays(cam) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(camera_mtx (3,3), k (5,), view_mtx (3,4)) float64 from a raw PROX camera dict."""
    return (np.asarray(cam["camera_mtx"], dtype=np.float64).reshape(3, 3),
            np.asarray(cam["k"], dtype=np.float64).reshape(-1),
            np.asarray(cam["view_mtx"], dtype=np.float64).reshape(3, 4))


_RAY_TABLES: dict = {}   # (K, k, shape) bytes -> (H * W, 2) undistorted rays; a few MB each
_RAY_TABLES_MAX = 4


def ir_pixel_rays(ir_cam, shape: tuple[int, int]) -> np.ndarray:
    """(H * W, 2) float64 normalised image coordinates (``cv2.undistortPoints``) of every pixel
    of an (H, W) = ``shape`` depth image, row-major; the same for every frame of a camera, so
    it is computed once and kept (the undistortion is most of an unprojection's cost)."""
    K, k, _ = _cam_arrays(ir_cam)
    h, w = int(shape[0]), int(shape[1])
    key = (K.tobytes(), k.tobytes(), h, w)
    table = _RAY_TABLES.get(key)
    if table is None:
        v, u = np.divmod(np.arange(h * w), w)
        uv = np.stack([u, v], axis=-1).astype(np.float64).reshape(1, -1, 2)
        table = cv2.undistortPoints(uv, K, k).reshape(-1, 2)
        if len(_RAY_TABLES) >= _RAY_TABLES_MAX:
            _RAY_TABLES.pop(next(iter(_RAY_TABLES)))
        _RAY_TABLES[key] = table
    return table


def unproject_pixels_to_common(u: np.ndarray, v: np.ndarray, d: np.ndarray, ir_cam,
                               image_shape: tuple[int, int] | None = None) -> np.ndarray:
    """IR pixels to 3D points in the common Kinect frame.

    u, v: (N,) pixel column / row of the (mirrored) depth image; d: (N,) depth, metres.
    ir_cam: the raw IR camera dict (``camera_mtx``, ``k``, ``view_mtx``).
    image_shape: (H, W) of the depth image when u, v are its integer pixels: the undistorted
    rays then come from ``ir_pixel_rays`` (the same values, computed once per camera).
    Returns (N, 3) float64, metres, common frame: ``cv2.undistortPoints`` -> normalised xy,
    times depth -> IR camera space, then ``(xyz - view[:, 3]) @ view[:, :3]``.
    """
    K, k, view = _cam_arrays(ir_cam)
    u = np.asarray(u).reshape(-1)
    v = np.asarray(v).reshape(-1)
    if len(u) == 0:
        return np.zeros((0, 3))
    if image_shape is not None and np.issubdtype(u.dtype, np.integer) and np.issubdtype(v.dtype, np.integer):
        xy = ir_pixel_rays(ir_cam, image_shape)[v * int(image_shape[1]) + u]
    else:
        uv = np.stack([u, v], axis=-1).astype(np.float64).reshape(1, -1, 2)
        xy = cv2.undistortPoints(uv, K, k).reshape(-1, 2)
    d = np.asarray(d, dtype=np.float64).reshape(-1, 1)
    xyz_ir = np.hstack([xy * d, d])
    return (xyz_ir - view[:, 3][None, :]) @ view[:, :3]


def unproject_depth_to_common(depth_m: np.ndarray, ir_cam) -> np.ndarray:
    """(H, W) float depth image, metres, mirrored -> (H, W, 3) float64 points, metres,
    common Kinect frame (PROX's ``unproject_depth_image``). ``ir_cam`` is the raw IR
    camera dict or a ``Calibration`` (its IR camera is used). Zero depth gives the IR
    camera centre."""
    if isinstance(ir_cam, Calibration):
        ir_cam = ir_cam.ir
    h, w = depth_m.shape
    v, u = np.divmod(np.arange(h * w), w)
    return unproject_pixels_to_common(u, v, depth_m.reshape(-1), ir_cam, image_shape=(h, w)).reshape(h, w, 3)


def common_to_color_cam(points_common: np.ndarray, calib: Calibration) -> np.ndarray:
    """(N, 3) metres, common frame -> (N, 3) float64 metres, colour-camera frame, with the
    colour ``view_mtx``."""
    view = calib.color_view
    return np.asarray(points_common, dtype=np.float64) @ view[:, :3].T + view[:, 3][None, :]


def project_to_color_pixels(points_common: np.ndarray, calib: Calibration) -> np.ndarray:
    """(N, 3) metres, common frame -> (N, 2) float64 colour pixels (u = column, v = row),
    ``cv2.projectPoints`` with the colour ``R``, ``T``, ``camera_mtx`` and ``k``."""
    pts = np.ascontiguousarray(points_common, dtype=np.float64).reshape(-1, 1, 3)
    if pts.shape[0] == 0:
        return np.zeros((0, 2))
    uv, _ = cv2.projectPoints(pts, calib.color_rvec, calib.color_tvec,
                              calib.color_intrinsics.K, calib.color_intrinsics.dist)
    return uv.reshape(-1, 2)


def _empty_scan() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)


def depth_to_color_scan(depth_m: np.ndarray, mask_color: np.ndarray, calib: Calibration,
                        color_image: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The body's depth points, PROX's ``create_scan(mask_on_color=True, coord='color')``.

    depth_m: (424, 512) float metres, mirrored. mask_color: (1080, 1920) bool, True on the
    body, mirrored. color_image: (1080, 1920, 3) uint8 RGB, mirrored, or None.
    Every depth pixel is unprojected with the IR camera into the common frame, projected
    into the colour image (rounded to the nearest pixel) and kept when it lands inside the
    image on the body mask and lies more than 1 cm in front of the colour camera.
    Pixels without depth (0) are skipped up front: in PROX they become the IR camera centre,
    which the same tests drop.
    Returns points (N, 3) float32, metres, colour-camera frame, in depth-pixel (row-major)
    order, and colours (N, 3) float32 RGB in [0, 1] (PROX's pink without a colour image).
    """
    mask_color = np.asarray(mask_color, dtype=bool)
    width, height = COLOR_SIZE
    if mask_color.shape != (height, width):
        raise ParameterError(f"colour mask has shape {mask_color.shape}, expected ({height}, {width})")
    if not mask_color.any():
        return _empty_scan()
    h, w = depth_m.shape
    flat = np.asarray(depth_m, dtype=np.float64).reshape(-1)
    idx = np.flatnonzero(np.isfinite(flat) & (flat > 0))
    v, u = np.divmod(idx, w)
    common = unproject_pixels_to_common(u, v, flat[idx], calib.ir, image_shape=(h, w))
    cam = common_to_color_cam(common, calib)
    front = cam[:, 2] > MIN_Z_M
    common, cam = common[front], cam[front]
    uv = project_to_color_pixels(common, calib)
    ok = np.all(np.isfinite(uv), axis=1) & np.all(np.abs(uv) < 1e7, axis=1)
    uv_int = np.zeros(uv.shape, dtype=np.int64)
    uv_int[ok] = np.round(uv[ok]).astype(np.int64)
    ok &= (uv_int[:, 0] >= 0) & (uv_int[:, 0] < width) & (uv_int[:, 1] >= 0) & (uv_int[:, 1] < height)
    ok[ok] = mask_color[uv_int[ok, 1], uv_int[ok, 0]]
    cam, uv_int = cam[ok], uv_int[ok]
    if color_image is None:
        colors = np.tile(np.asarray(DEFAULT_SCAN_COLOR, np.float32), (len(cam), 1))
    else:
        colors = np.asarray(color_image)[uv_int[:, 1], uv_int[:, 0], :3].astype(np.float32) / 255.0
    return cam.astype(np.float32), colors.astype(np.float32)
