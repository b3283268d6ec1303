"""Images and meshes as file bytes (for ``atomic_write_bytes``): PNG and JPEG through OpenCV,
binary PLY through trimesh.

``img`` is what ``cv2.imencode`` takes: (H, W) uint8 / uint16, or (H, W, 3) uint8 in BGR order.
"""
from __future__ import annotations

from typing import cast

import cv2
import numpy as np

from ..errors import FZError


def encode_png(img: np.ndarray) -> bytes:
    """PNG file bytes of ``img`` (lossless; uint16 stays 16-bit)."""
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise FZError("could not encode a PNG")
    return buf.tobytes()


def encode_jpg(img: np.ndarray, quality: int) -> bytes:
    """JPEG file bytes of the uint8 ``img`` at ``quality`` (0-100)."""
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise FZError("could not encode a JPEG")
    return buf.tobytes()


def encode_ply(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """Binary PLY file bytes of the mesh (V, 3) ``vertices`` and (F, 3) ``faces``, as given (not
    merged or cleaned)."""
    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
    return cast(bytes, mesh.export(file_type="ply", encoding="binary"))
