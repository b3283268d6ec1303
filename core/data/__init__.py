"""Reading PROX-layout datasets and writing fits in PROX's result layout.

Blender-free: numpy, OpenCV and trimesh only.
"""
from .atomic import atomic_write_bytes, atomic_write_json, atomic_write_text
from .calibration import load_calibration
from .depth import depth_png_to_metres, depth_to_color_scan, unproject_depth_to_common
from .frames import iter_frames, select_frames
from .keypoints import read_openpose_json
from .prox import ProxDataset, read_body_mask, read_color_image, read_depth_image
from .types import Calibration, CameraIntrinsics, Frame, Scene, SDFGrid
from .writer import (PROX_SHAPES, NotAResultsFile, ResultExists, fit_paths, frame_status, is_done, read_fit,
                     read_fit_mesh, read_fit_params, remove_fit, write_fit)

__all__ = [
    "atomic_write_bytes", "atomic_write_json", "atomic_write_text",
    "load_calibration",
    "depth_png_to_metres", "depth_to_color_scan", "unproject_depth_to_common",
    "iter_frames", "select_frames",
    "read_openpose_json",
    "ProxDataset", "read_body_mask", "read_color_image", "read_depth_image",
    "Calibration", "CameraIntrinsics", "Frame", "Scene", "SDFGrid",
    "PROX_SHAPES", "NotAResultsFile", "ResultExists", "fit_paths", "frame_status", "is_done", "read_fit",
    "read_fit_mesh", "read_fit_params", "remove_fit", "write_fit",
]
