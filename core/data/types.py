"""Plain data containers the PROX reader returns.

Frames and units:

* colour-camera frame: the Kinect colour camera, OpenCV convention (x right, y down,
  z forward), metres;
* world frame: the scene's frame given by ``cam2world`` (z up for PROX scenes), metres;
* images are stored *mirrored* (``cv2.flip(., 1)``), the frame PROX's keypoints and
  calibration live in.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

COLOR_SIZE = (1920, 1080)  # (width, height) of colour images and colour masks, pixels
DEPTH_SIZE = (512, 424)  # (width, height) of depth images, pixels


@dataclass
class CameraIntrinsics:
    """Pinhole intrinsics plus OpenCV distortion.

    fx, fy, cx, cy: pixels. width, height: image size in pixels.
    dist: (5,) float64, OpenCV order (k1, k2, p1, p2, k3). The source cameras of a capture
    (``core.capture.layout``) may hold OpenCV's longer models too (8, 12 or 14 coefficients),
    which only OpenCV's undistortion reads; every camera of a dataset has 5.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: np.ndarray

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_matrix(cls, K: np.ndarray, dist: np.ndarray, width: int, height: int) -> "CameraIntrinsics":
        """Build from a (3, 3) camera matrix and (5,) distortion (the skew term is ignored)."""
        K = np.asarray(K, dtype=np.float64)
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height),
                   np.asarray(dist, dtype=np.float64).reshape(5))


@dataclass
class Calibration:
    """The two Kinect cameras of ``calibration/{Color,IR}.json``.

    color, ir: the raw JSON dicts (keys camera_mtx, k, view_mtx, R, T, f, c), kept for code
    that follows PROX literally.
    color_intrinsics, ir_intrinsics: parsed intrinsics (colour 1920x1080, IR 512x424).
    color_view, ir_view: (3, 4) float64 ``view_mtx``: common (Kinect) frame -> that camera,
    ``p_cam = view[:, :3] @ p_common + view[:, 3]``, metres.
    color_rvec, color_tvec: (3,) float64 Rodrigues vector and translation of the colour
    camera (``R``, ``T``), the pose ``cv2.projectPoints`` uses, common frame -> colour camera.
    """

    color: dict
    ir: dict
    color_intrinsics: CameraIntrinsics
    ir_intrinsics: CameraIntrinsics
    color_view: np.ndarray
    ir_view: np.ndarray
    color_rvec: np.ndarray
    color_tvec: np.ndarray
    path: Path | None = None


@dataclass
class SDFGrid:
    """Signed distance field of a scene on a regular grid, world frame, metres.

    values: (D, D, D) float32, indexed [x, y, z]; negative inside geometry.
    grid_min, grid_max: (3,) float64, world-frame corners of the grid (the first and last
    sample positions along each axis), metres.
    dim: D, samples per axis.
    """

    values: np.ndarray
    grid_min: np.ndarray
    grid_max: np.ndarray
    dim: int

    @property
    def voxel_size(self) -> np.ndarray:
        """(3,) float64, metres between neighbouring samples along x, y, z."""
        return (self.grid_max - self.grid_min) / max(self.dim - 1, 1)


@dataclass
class Scene:
    """A PROX scene.

    vertices: (V, 3) float32, metres, world frame. faces: (F, 3) int64.
    cam2world: (4, 4) float64, colour-camera frame -> world frame (None: not known, e.g. a
    scene file read on its own). sdf: the scene's signed distance grid, or None when ``sdf/``
    has none. path: the ``.ply`` file (None for a scene made in memory).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    cam2world: np.ndarray | None
    sdf: SDFGrid | None
    path: Path | None

    def mesh(self):
        """The scene as a ``trimesh.Trimesh`` (world frame, vertex order kept)."""
        import trimesh

        return trimesh.Trimesh(vertices=self.vertices, faces=self.faces, process=False)


@dataclass
class Frame:
    """One RGB-D frame of a recording, everything mirrored like PROX does on load.

    color: (1080, 1920, 3) uint8 RGB, or None when loaded with ``with_color=False``.
    depth_m: (424, 512) float32, metres, 0 where the sensor has no depth.
    mask: (1080, 1920) bool, True on the body (from ``BodyIndexColor``).
    keypoints: (25, 3) float32 OpenPose BODY_25 (x, y, confidence), colour pixels, or None.
    hand_left, hand_right: (21, 3) float32 or None. face: (70, 3) float32 or None.
    gender: ``"male"``, ``"female"``... from the keypoint file, or None.
    scan_cam: (N, 3) float32, metres, colour-camera frame: depth points on the body mask.
    scan_colors: (N, 3) float32 RGB in [0, 1] (PROX's pink when the colour is not loaded).
    scan_world: (N, 3) float32, metres, world frame (``cam2world`` applied to ``scan_cam``).
    flags: conditions found while loading: ``no_keypoints``, ``multiple_people``,
    ``ambiguous_person`` (the mask could not tell several people apart; the most confident is
    ``keypoints``), ``empty_mask``, ``full_mask`` (the mask covers the whole image), ``empty_scan``.
    scene: the scene name of the recording.
    cam2world: (4, 4) float64 colour camera -> world, the one used for ``scan_world``.
    other_poses: (25, 3) float32 poses of the people the mask could not tell from ``keypoints``
    (``ambiguous_person``); a warm-started fit takes the one its previous body agrees with.
    """

    recording: str
    name: str
    index: int
    color: np.ndarray | None
    depth_m: np.ndarray
    mask: np.ndarray
    keypoints: np.ndarray | None
    hand_left: np.ndarray | None
    hand_right: np.ndarray | None
    face: np.ndarray | None
    gender: str | None
    scan_cam: np.ndarray
    scan_colors: np.ndarray
    scan_world: np.ndarray
    flags: list[str] = field(default_factory=list)
    scene: str = ""
    cam2world: np.ndarray | None = None
    other_poses: list = field(default_factory=list)
