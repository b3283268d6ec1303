"""Which world points the cameras can see at all: inside the colour image (where the mask and the
keypoints are) and, with the dataset's calibration, inside the depth image (where the scan
points come from). A body part outside either image has no scan points by construction, so
the depth terms must not match it (a seated person's legs below the image's lower edge are
not missing from the scan, they are out of view).

The same holds where scan cleaning dropped points that may be the person's (``scan_clean.py``:
outside the confident keypoints' box, far from the scan's middle): the scan says nothing there
any more, so ``LostCells`` marks those pixels and ``in_view`` leaves them out too (the feet of a
person whose foot keypoints are hidden would otherwise be pulled away from their own scan
points, which the keypoint box dropped).

Frames: world (scene), colour camera (``camera.py``), common Kinect frame and IR camera
(``core.data.types.Calibration``), metres; pixels of the mirrored images.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

MIN_DEPTH = 0.01   # metres: points closer to a camera than this are not in its view
NEAR = 1.3         # the pinhole pre-test's half-extent, in half image sizes (see ``in_view``)


def in_image(uv: np.ndarray, z: np.ndarray, width: int, height: int) -> np.ndarray:
    """(N,) bool: pixels ``uv`` (N, 2) (column, row) inside a ``width`` x ``height`` image,
    for points at camera depth ``z`` (N,) metres in front of the camera."""
    return ((z > MIN_DEPTH) & (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height))


@dataclass(frozen=True)
class LostCells:
    """Colour-image cells of ``stride`` pixels where the scan lost points: cells (H', W') bool."""

    cells: np.ndarray
    stride: int

    @classmethod
    def of_points(cls, points_world: np.ndarray, camera, stride: int = 8, grow: int = 1) -> "LostCells":
        """The cells of ``points_world`` (N, 3) in ``camera``'s image, grown by ``grow`` cells (a
        depth pixel covers about 4 colour pixels: growing closes the gaps between them)."""
        h, w = int(np.ceil(camera.height / stride)), int(np.ceil(camera.width / stride))
        cells = np.zeros((h, w), bool)
        uv, z = camera.project_cam_np(camera.to_cam_np(points_world))
        ok = in_image(uv, z, camera.width, camera.height)
        c = np.floor(uv[ok] / stride).astype(np.int64)
        cells[c[:, 1], c[:, 0]] = True
        if grow > 0 and cells.any():
            from scipy.ndimage import binary_dilation

            cells = binary_dilation(cells, structure=np.ones((3, 3), bool), iterations=int(grow))
        return cls(cells, int(stride))

    def contains(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """(N,) bool: colour pixels ``uv`` (N, 2) of points at depth ``z`` (N,) in a lost cell."""
        h, w = self.cells.shape
        c = np.floor(uv / self.stride).astype(np.int64)
        ok = in_image(c, z, w, h)   # the cell grid is an image of w x h cells
        out = np.zeros(len(uv), bool)
        out[ok] = self.cells[c[ok, 1], c[ok, 0]]
        return out


def in_view(points_world: np.ndarray, camera, calibration=None, lost: LostCells | None = None) -> np.ndarray:
    """(N,) bool: ``points_world`` (N, 3) inside the colour image of ``camera`` (a
    ``camera.Camera``) and, when ``calibration`` (``core.data.types.Calibration``) is given,
    inside the depth image of its IR camera too, projected with the IR camera's distortion (the
    depth image's pixels are distorted; the fit's colour camera is a pinhole, ``camera.py``);
    with ``lost``, also outside its cells."""
    p = np.asarray(points_world, np.float64).reshape(-1, 3)
    cam = camera.to_cam_np(p)
    uv, z = camera.project_cam_np(cam)
    ok = in_image(uv, z, camera.width, camera.height)
    if lost is not None:
        ok &= ~lost.contains(uv, z)
    if calibration is None or not ok.any():
        return ok
    cv, iv = calibration.color_view, calibration.ir_view
    common = np.linalg.solve(cv[:, :3], (cam[ok] - cv[:, 3]).T).T      # colour camera -> common
    ir = common @ iv[:, :3].T + iv[:, 3]                              # common -> IR camera
    K = calibration.ir_intrinsics
    zi = ir[:, 2]
    idx = np.flatnonzero(ok)
    # a loose pinhole test first: OpenCV's distortion polynomial folds points far outside the
    # image back into it, so only points near the image are projected with the distortion
    with np.errstate(divide="ignore", invalid="ignore"):
        uvi = np.stack([K.fx * ir[:, 0] / zi + K.cx, K.fy * ir[:, 1] / zi + K.cy], axis=1)
    near = (zi > MIN_DEPTH) & (np.abs(uvi[:, 0] - K.width / 2) < NEAR * K.width / 2) \
        & (np.abs(uvi[:, 1] - K.height / 2) < NEAR * K.height / 2)
    seen = np.zeros(len(idx), bool)
    if near.any():
        uvd, _ = cv2.projectPoints(np.ascontiguousarray(ir[near]).reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                   K.K, np.asarray(K.dist, np.float64))
        seen[near] = in_image(uvd.reshape(-1, 2), zi[near], K.width, K.height)
    ok[idx] = seen
    return ok
