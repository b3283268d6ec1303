"""Intel RealSense recordings as a plain capture folder, read by the RealSense SDK's own file
playback (``pyrealsense2``; no camera needed).

The SDK plays ``.bag`` files (ROS 1, what the RealSense Viewer and SDK 2.55 and older record)
and ``.db3`` files (ROS 2 bags, what SDK 2.56+ records). Each synchronised depth + colour frame
set becomes ``color/<i>.png`` and ``depth/<i>.png`` (the raw 16-bit depth), and the streams'
intrinsics, the depth-to-colour extrinsics and the depth unit go to ``intrinsics.json``: the
depth is not registered to colour, the importer does that with the recorded calibration.

Lens models: RealSense's Brown-Conrady and modified Brown-Conrady map ideal to distorted
pixels like OpenCV's 5-coefficient model and are passed on as they are; the inverse
Brown-Conrady (distorted -> ideal, some colour cameras) is turned into the forward 5-coefficient
model that best matches it (least squares over the image); the fisheye models are refused.

The SDK's Python module loads only where the system has libusb-1.0 (Linux: the package
``libusb-1.0-0``; the Windows wheel carries it; there is no macOS wheel).
"""
from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import cv2
import numpy as np

from ..data.atomic import atomic_write_bytes, atomic_write_json
from ..data.file_bytes import encode_png
from ..errors import InputFileError, ParameterError

EXTENSIONS = (".bag", ".db3")
PLAYBACK_TIMEOUT_S = 3600   # a recording that has not played out in an hour is stuck
START_TIMEOUT_S = 5.0       # nor one that has not begun to play in this time
INSTALL_HINT = ("pip install pyrealsense2 (on Linux also the system's libusb-1.0, e.g. apt install "
                "libusb-1.0-0; there is no macOS wheel)")


def load_sdk():
    """The ``pyrealsense2`` module, or ``ParameterError`` saying what to install."""
    try:
        import pyrealsense2 as rs
    except (ImportError, OSError) as e:
        raise ParameterError(f"reading RealSense recordings needs the RealSense SDK's Python module ({e}): "
                             f"{INSTALL_HINT}") from e
    return rs


def forward_from_inverse(coeffs, fx: float, fy: float, cx: float, cy: float, width: int, height: int) -> np.ndarray:
    """(5,) OpenCV (k1, k2, p1, p2, k3) of the forward model (ideal -> distorted) that best matches
    RealSense's inverse Brown-Conrady ``coeffs`` (distorted -> ideal normalised coordinates, in
    RealSense's order k1, k2, p1, p2, k3), least squares over a grid of the image's pixels."""
    k1, k2, p1, p2, k3 = (float(c) for c in coeffs)
    u, v = np.meshgrid(np.linspace(0, width - 1, 40), np.linspace(0, height - 1, 30))
    xd, yd = ((u - cx) / fx).ravel(), ((v - cy) / fy).ravel()
    # RealSense's rs2_deproject_pixel_to_point for RS2_DISTORTION_INVERSE_BROWN_CONRADY
    r2 = xd * xd + yd * yd
    f = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    x = xd * f + 2 * p1 * xd * yd + p2 * (r2 + 2 * xd * xd)
    y = yd * f + 2 * p2 * xd * yd + p1 * (r2 + 2 * yd * yd)
    # forward model: xd = x (1 + K1 r^2 + K2 r^4 + K3 r^6) + 2 P1 x y + P2 (r^2 + 2 x^2), likewise y;
    # linear in (K1, K2, P1, P2, K3)
    r2 = x * x + y * y
    ax = np.stack([x * r2, x * r2 ** 2, 2 * x * y, r2 + 2 * x * x, x * r2 ** 3], 1)
    ay = np.stack([y * r2, y * r2 ** 2, r2 + 2 * y * y, 2 * x * y, y * r2 ** 3], 1)
    A = np.concatenate([ax, ay])
    b = np.concatenate([xd - x, yd - y])
    return np.linalg.lstsq(A, b, rcond=None)[0]


def _pinhole(rs, intr, path: Path, stream: str) -> dict:
    model = intr.model
    coeffs = np.asarray(list(intr.coeffs)[:5], np.float64)
    if model == rs.distortion.inverse_brown_conrady and np.any(coeffs != 0):
        coeffs = forward_from_inverse(coeffs, intr.fx, intr.fy, intr.ppx, intr.ppy, intr.width, intr.height)
    elif model not in (rs.distortion.none, rs.distortion.brown_conrady, rs.distortion.modified_brown_conrady,
                       rs.distortion.inverse_brown_conrady):
        raise InputFileError(path, f"the {stream} stream's lens model {model} is not supported (pinhole and "
                                   "Brown-Conrady models only)")
    return {"fx": float(intr.fx), "fy": float(intr.fy), "cx": float(intr.ppx), "cy": float(intr.ppy),
            "width": int(intr.width), "height": int(intr.height), "distortion": coeffs.tolist()}


def _rgb(rs, frame, path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a colour frame in any of the SDK's common colour formats."""
    data = np.asanyarray(frame.get_data())
    fmt = frame.get_profile().format()
    if fmt == rs.format.rgb8:
        return data
    if fmt == rs.format.bgr8:
        return data[:, :, ::-1]
    if fmt in (rs.format.rgba8, rs.format.bgra8):
        return data[:, :, :3] if fmt == rs.format.rgba8 else data[:, :, 2::-1]
    if fmt == rs.format.yuyv:
        return cv2.cvtColor(data.reshape(frame.get_height(), frame.get_width(), 2), cv2.COLOR_YUV2RGB_YUYV)
    raise InputFileError(path, f"colour format {fmt} is not supported (rgb8, bgr8, rgba8, bgra8, yuyv)")


def realsense_to_plain(path, out, max_frames: int | None = None) -> int:
    """Play the RealSense recording ``path`` (``.bag`` / ``.db3``) into the plain capture folder
    ``out``; returns the number of frames written. ``InputFileError`` naming the file when the
    SDK cannot play it or a depth or colour stream is missing.

    The playback is not real time and every frame of both streams is written from the sensors'
    callbacks (the SDK's frame syncer may drop frame sets); a depth frame is then paired with the
    colour frame nearest in time, within half a frame period."""
    path, out = Path(path), Path(out)
    rs = load_sdk()
    if not path.is_file():
        raise InputFileError(path, "file not found")
    try:
        device = rs.context().load_device(str(path))
    except RuntimeError as e:
        raise InputFileError(path, f"the RealSense SDK cannot play it ({e})") from e
    playback = device.as_playback()
    playback.set_real_time(False)  # every recorded frame, as fast as it is read
    chosen: dict = {}
    for sensor in device.query_sensors():
        for prof in sensor.get_stream_profiles():
            kind = prof.stream_type()
            if kind in (rs.stream.depth, rs.stream.color) and prof.is_video_stream_profile() and kind not in chosen:
                chosen[kind] = (sensor, prof.as_video_stream_profile())
    for kind, name in ((rs.stream.depth, "depth"), (rs.stream.color, "colour")):
        if kind not in chosen:
            raise InputFileError(path, f"the recording has no {name} stream")
    dprof, cprof = chosen[rs.stream.depth][1], chosen[rs.stream.color][1]
    ext = dprof.get_extrinsics_to(cprof)
    T = np.eye(4)
    T[:3, :3] = np.asarray(ext.rotation, np.float64).reshape(3, 3).T  # stored column-major
    T[:3, 3] = np.asarray(ext.translation, np.float64)
    intr = {"comment": f"from the RealSense recording {path.name}",
            "color": _pinhole(rs, cprof.get_intrinsics(), path, "colour"),
            "depth": _pinhole(rs, dprof.get_intrinsics(), path, "depth"),
            "depth_to_color": T.tolist()}
    raw = out / "raw"
    raw.mkdir(parents=True, exist_ok=True)
    seen: dict = {"depth": [], "color": [], "units": None, "errors": []}

    def on_frame(frame):  # the SDK's thread: write the frame at once, remember its time
        try:
            kind = "depth" if frame.get_profile().stream_type() == rs.stream.depth else "color"
            i = len(seen[kind])
            if kind == "depth":
                seen["units"] = seen["units"] or float(frame.as_depth_frame().get_units())
                img = np.asanyarray(frame.get_data()).astype(np.uint16)
            else:
                img = _rgb(rs, frame.as_video_frame(), path)[:, :, ::-1]
            atomic_write_bytes(raw / f"{kind}_{i:06d}.png", encode_png(img))
            seen[kind].append(float(frame.get_timestamp()))
        except Exception as e:  # reported after the playback, never lost in the SDK's thread
            seen["errors"].append(e)

    sensors: dict = {}   # a sensor may carry both streams: open it once with its profiles
    for sensor, prof in chosen.values():
        sensors.setdefault(id(sensor), (sensor, []))[1].append(prof)
    for sensor, profs in sensors.values():
        sensor.open(profs if len(profs) > 1 else profs[0])
    try:
        for sensor, _ in sensors.values():
            sensor.start(on_frame)
        t0 = time.monotonic()
        started = False   # the status reads "stopped" until the playback has begun
        while True:
            status = playback.current_status()
            started = started or status == rs.playback_status.playing or bool(seen["depth"] or seen["color"])
            waited = time.monotonic() - t0
            if status == rs.playback_status.stopped and (started or waited > START_TIMEOUT_S):
                break
            if waited > PLAYBACK_TIMEOUT_S:
                raise InputFileError(path, f"the playback did not end within {PLAYBACK_TIMEOUT_S} s")
            time.sleep(0.02)
    finally:
        for sensor, _ in sensors.values():
            try:
                sensor.stop()
                sensor.close()
            except RuntimeError:
                pass
    if seen["errors"]:
        err = seen["errors"][0]
        raise err if isinstance(err, InputFileError) else InputFileError(path, f"cannot read a frame ({err})")
    pairs = pair_by_time(seen["depth"], seen["color"])
    if max_frames is not None:
        pairs = pairs[:max_frames]
    if not pairs:
        raise InputFileError(path, "the recording holds no depth frame with a colour frame at the same time")
    (out / "color").mkdir(exist_ok=True)
    (out / "depth").mkdir(exist_ok=True)
    for n, (d, c) in enumerate(pairs):
        os.replace(raw / f"depth_{d:06d}.png", out / "depth" / f"{n:05d}.png")
        os.replace(raw / f"color_{c:06d}.png", out / "color" / f"{n:05d}.png")
    shutil.rmtree(raw, ignore_errors=True)
    intr["depth_scale"] = seen["units"] if seen["units"] and seen["units"] > 0 else 0.001
    atomic_write_json(out / "intrinsics.json", intr)
    return len(pairs)


def pair_by_time(depth_ms: list[float], color_ms: list[float]) -> list[tuple[int, int]]:
    """(depth index, colour index) pairs: each depth frame with the colour frame nearest in time
    (milliseconds), kept when within half the median colour frame period; each colour frame once."""
    if not depth_ms or not color_ms:
        return []
    c = np.asarray(color_ms, np.float64)
    period = float(np.median(np.diff(np.sort(c)))) if len(c) > 1 else np.inf
    tol = period / 2 if np.isfinite(period) and period > 0 else np.inf
    pairs, used = [], set()
    for i, t in enumerate(depth_ms):
        j = int(np.argmin(np.abs(c - t)))
        if abs(c[j] - t) <= tol and j not in used:
            pairs.append((i, j))
            used.add(j)
    return pairs
