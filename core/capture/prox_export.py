"""A PROX-layout recording written back out as a plain capture folder (colour, depth,
intrinsics only): how the synthetic recordings become test and benchmark input for
``fz capture import``, and a way to re-import a PROX recording with the built-in detector."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..data.atomic import atomic_write_bytes, atomic_write_json
from ..data.file_bytes import encode_png
from ..data.prox import ProxDataset
from ..errors import FZError

PLAIN_DEPTH_SCALE = 0.001  # the written depth PNGs: millimetres, like Azure Kinect and RealSense


def _pinhole_json(K: np.ndarray, dist, width: int, height: int) -> dict:
    return {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
            "width": int(width), "height": int(height), "distortion": [float(x) for x in np.ravel(dist)]}


def export_plain(data, recording: str, out, frames: list[str] | None = None) -> list[str]:
    """Write ``color/<frame>.png``, ``depth/<frame>.png`` (uint16 mm) and ``intrinsics.json`` of a
    recording (its images as the reader returns them, i.e. the real, unmirrored view) under ``out``.
    Returns the frame names written."""
    ds = ProxDataset(data)
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise FZError(f"{out}: output folder is not empty")
    calib = ds.calibration()
    vc, vi = np.eye(4), np.eye(4)
    vc[:3], vi[:3] = calib.color_view, calib.ir_view
    depth_to_color = vc @ np.linalg.inv(vi)
    ci, ii = calib.color_intrinsics, calib.ir_intrinsics
    atomic_write_json(out / "intrinsics.json", {
        "color": _pinhole_json(ci.K, ci.dist, ci.width, ci.height),
        "depth": _pinhole_json(ii.K, ii.dist, ii.width, ii.height),
        "depth_to_color": depth_to_color.tolist(), "depth_scale": PLAIN_DEPTH_SCALE})
    names = frames if frames is not None else ds.frames(recording)
    for name in names:
        f = ds.load_frame(recording, name)
        assert f.color is not None
        atomic_write_bytes(out / "color" / f"{name}.png", encode_png(f.color[:, :, ::-1]))
        raw = np.clip(np.round(f.depth_m.astype(np.float64) / PLAIN_DEPTH_SCALE), 0, 65535).astype(np.uint16)
        atomic_write_bytes(out / "depth" / f"{name}.png", encode_png(raw))
    return list(names)
