"""Any camera onto the image sizes the PROX reader expects (colour 1920x1080, depth 512x424).

Each image is undistorted and scaled uniformly to fit the target size, centred, with the rest
padded (black colour, no depth, no body), so every ray keeps its direction: the new camera is a
distortion-free pinhole ``K' = S K`` (``target_camera``). Depth values are z in the depth
camera's frame, which an undistortion leaves unchanged, and are resampled by nearest neighbour
(no blending across a depth edge).

The written calibration (``calibration_dicts``) takes the colour camera as PROX's "common"
frame: colour ``view_mtx`` = [I | 0], IR ``view_mtx`` = colour -> depth camera.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..data.types import COLOR_SIZE, DEPTH_SIZE, CameraIntrinsics


@dataclass
class Resampler:
    """Remap tables from a source camera to a target pinhole: ``src`` (the capture's camera),
    ``dst`` (distortion-free, target size), map_x, map_y (H', W') float32 source pixel per target
    pixel (-1 outside the source image)."""

    src: CameraIntrinsics
    dst: CameraIntrinsics
    map_x: np.ndarray
    map_y: np.ndarray

    def color(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 -> (H', W', 3) uint8, bilinear, black padding."""
        return cv2.remap(rgb, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=(0.0, 0.0, 0.0))

    def depth(self, depth_m: np.ndarray) -> np.ndarray:
        """(H, W) float32 metres -> (H', W') float32 metres, nearest neighbour, 0 padding."""
        return cv2.remap(depth_m.astype(np.float32), self.map_x, self.map_y, cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=(0.0,))


def target_camera(src: CameraIntrinsics, size: tuple[int, int]) -> CameraIntrinsics:
    """The distortion-free pinhole of ``size`` (width, height) that sees what ``src`` sees,
    scaled uniformly (the whole source image fits) and centred."""
    tw, th = size
    s = min(tw / src.width, th / src.height)
    ox, oy = (tw - s * src.width) / 2.0, (th - s * src.height) / 2.0
    return CameraIntrinsics(src.fx * s, src.fy * s, (src.cx + 0.5) * s - 0.5 + ox, (src.cy + 0.5) * s - 0.5 + oy,
                   int(tw), int(th), np.zeros(5))


def make_resampler(src: CameraIntrinsics, size: tuple[int, int]) -> Resampler:
    """Remap tables from ``src`` onto a ``size`` (width, height) distortion-free pinhole."""
    dst = target_camera(src, size)
    map_x, map_y = cv2.initUndistortRectifyMap(src.K, src.dist, np.eye(3), dst.K, (dst.width, dst.height), cv2.CV_32FC1)
    # pixels whose source lies outside the source image get -1, so remap pads them
    outside = (map_x < -0.5) | (map_x > src.width - 0.5) | (map_y < -0.5) | (map_y > src.height - 0.5)
    map_x[outside], map_y[outside] = -1e6, -1e6
    return Resampler(src, dst, map_x, map_y)


def color_resampler(color: CameraIntrinsics) -> Resampler:
    return make_resampler(color, COLOR_SIZE)


def depth_resampler(depth: CameraIntrinsics) -> Resampler:
    return make_resampler(depth, DEPTH_SIZE)


def calibration_dicts(color_dst: CameraIntrinsics, depth_dst: CameraIntrinsics, depth_to_color: np.ndarray) -> tuple[dict, dict]:
    """(Color.json, IR.json) in PROX's format for the resampled cameras; the common frame is the
    colour camera's, so IR ``view_mtx`` = inverse(depth_to_color)[:3]."""
    color_to_depth = np.linalg.inv(np.asarray(depth_to_color, dtype=np.float64))
    color = {
        "camera_mtx": color_dst.K.tolist(), "k": [0.0] * 5,
        "view_mtx": np.hstack([np.eye(3), np.zeros((3, 1))]).tolist(),
        "R": [0.0, 0.0, 0.0], "T": [0.0, 0.0, 0.0],
        "f": [color_dst.fx, color_dst.fy], "c": [color_dst.cx, color_dst.cy],
    }
    ir = {
        "camera_mtx": depth_dst.K.tolist(), "k": [0.0] * 5,
        "view_mtx": color_to_depth[:3].tolist(),
        "R": cv2.Rodrigues(color_to_depth[:3, :3])[0].ravel().tolist(), "T": color_to_depth[:3, 3].tolist(),
        "f": [depth_dst.fx, depth_dst.fy], "c": [depth_dst.cx, depth_dst.cy],
    }
    return color, ir
