"""Tiny plain capture folders (``color/``, ``depth/``, ``intrinsics.json``) whose answers are known.

The room (world frame, z up, metres): a floor at z = 0, two walls meeting in a corner, a table
box; the "person" is a red box standing on the floor. A camera 1.3 m above the floor looks at it
pitched down by 20 degrees. Colour and depth are ray cast (``core.geometry.raycast``): the
colour image is grey with the person red, the depth is z in the depth camera's frame (uint16 mm
PNGs). ``RedDetector`` finds the person as the red pixels: a real detector with a known answer,
so the importer's plumbing is tested without a network.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from core.capture.detector import Detection

CAM_HEIGHT = 1.3
PITCH_DEG = 20.0
PERSON_CENTER = np.array([0.2, 2.4, 0.85])  # world, metres: a 0.45 x 0.3 x 1.7 box standing on the floor
PERSON_EXTENTS = np.array([0.45, 0.3, 1.7])


def room_mesh(with_person: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64, (F, 3) int64 world-frame triangles of the room (and the person box)."""
    import trimesh

    parts = [trimesh.creation.box(extents=(8.0, 8.0, 0.1), transform=_t([0, 2.0, -0.05])),   # floor, top at z = 0
             trimesh.creation.box(extents=(8.0, 0.1, 3.0), transform=_t([0, 4.55, 1.5])),    # back wall
             trimesh.creation.box(extents=(0.1, 8.0, 3.0), transform=_t([-2.2, 2.0, 1.5])),  # left wall
             trimesh.creation.box(extents=(0.8, 0.6, 0.75), transform=_t([1.3, 3.0, 0.375]))]  # table
    if with_person:
        parts.append(trimesh.creation.box(extents=PERSON_EXTENTS, transform=_t(PERSON_CENTER)))
    m = trimesh.util.concatenate(parts)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def _t(c) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = c
    return T


def true_cam2world() -> np.ndarray:
    """(4, 4) colour camera (OpenCV) -> world: at (0, 0, CAM_HEIGHT) looking along +y, pitched down."""
    a = np.deg2rad(PITCH_DEG)
    fwd = np.array([0.0, np.cos(a), -np.sin(a)])
    x = np.array([1.0, 0.0, 0.0])
    y = np.cross(fwd, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, fwd], axis=1)
    T[:3, 3] = [0.0, 0.0, CAM_HEIGHT]
    return T


def _render(V, F, labels_person: np.ndarray, T_world_cam: np.ndarray, K: np.ndarray, w: int, h: int):
    """(z-depth (h, w) metres, 0 = miss; person (h, w) bool)."""
    from core.geometry.raycast import RayCaster

    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    dirs = rays @ T_world_cam[:3, :3].T
    dist, tri = RayCaster(V, F).first_hit(np.broadcast_to(T_world_cam[:3, 3], dirs.shape), dirs)
    z = np.where(np.isfinite(dist), dist / np.linalg.norm(rays, axis=1), 0.0)
    person = (tri >= 0) & labels_person[np.maximum(tri, 0)]
    return z.reshape(h, w), person.reshape(h, w)


@dataclass
class PlainCapture:
    root: Path
    color_K: np.ndarray
    cam2world: np.ndarray
    person_frames: list[bool]


def write_plain_capture(root, frames: int = 2, registered: bool = True, person_in: list[bool] | None = None,
                        color_size=(320, 240), depth_size=(160, 120), depth_offset_m: float = 0.05) -> PlainCapture:
    """A plain capture under ``root``: ``frames`` frames (``person_in[i]`` False: frame i has
    nobody). registered: depth on the colour camera (no ``depth`` key); else its own camera
    ``depth_offset_m`` to the colour camera's right, with intrinsics and ``depth_to_color``."""
    root = Path(root)
    person_in = person_in if person_in is not None else [True] * frames
    cw, ch = color_size
    dw, dh = depth_size
    Kc = np.array([[0.8 * cw, 0, cw / 2 - 0.5], [0, 0.8 * cw, ch / 2 - 0.5], [0, 0, 1.0]])
    Kd = np.array([[0.75 * dw, 0, dw / 2 + 1.0], [0, 0.75 * dw, dh / 2 - 1.0], [0, 0, 1.0]])
    c2w = true_cam2world()
    d2c = np.eye(4)
    if not registered:
        d2c[:3, 3] = [depth_offset_m, 0.0, 0.0]  # the depth camera sits this far to the colour camera's right
    intr: dict = {"color": {"fx": Kc[0, 0], "fy": Kc[1, 1], "cx": Kc[0, 2], "cy": Kc[1, 2], "width": cw, "height": ch,
                            "distortion": [0, 0, 0, 0, 0]}, "depth_scale": 0.001}
    if not registered:
        intr["depth"] = {"fx": Kd[0, 0], "fy": Kd[1, 1], "cx": Kd[0, 2], "cy": Kd[1, 2], "width": dw, "height": dh}
        intr["depth_to_color"] = d2c.tolist()
    else:
        Kd = Kc * [[dw / cw], [dh / ch], [1]]
        Kd[0, 2], Kd[1, 2] = (Kc[0, 2] + 0.5) * dw / cw - 0.5, (Kc[1, 2] + 0.5) * dh / ch - 0.5
    (root / "color").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(parents=True, exist_ok=True)
    (root / "intrinsics.json").write_text(json.dumps(intr))
    for i, has_person in enumerate(person_in):
        V, F = room_mesh(with_person=has_person)
        n_room = len(room_mesh(with_person=False)[1])
        is_person = np.arange(len(F)) >= n_room
        zc, pc = _render(V, F, is_person, c2w, Kc, cw, ch)
        zd, _ = _render(V, F, is_person, c2w @ d2c, Kd, dw, dh)
        rgb = np.full((ch, cw, 3), 150, np.uint8)
        shade = np.clip(60 + 40 * zc, 0, 255).astype(np.uint8)  # some texture: darker when near
        rgb[..., 1] = shade
        rgb[pc] = (220, 30, 30)
        assert cv2.imwrite(str(root / "color" / f"{i:04d}.png"), rgb[:, :, ::-1])
        assert cv2.imwrite(str(root / "depth" / f"{i:04d}.png"), np.round(zd * 1000).astype(np.uint16))
    return PlainCapture(root, Kc, c2w, list(person_in))


class RedDetector:
    """The person = the red pixels; keypoints: nose at the top, neck, mid-hip and hips at the
    middle of the red region (confidence 0.9), the rest 0."""

    name = "red"

    def detect(self, rgb: np.ndarray) -> Detection | None:
        mask = (rgb[..., 0] > 180) & (rgb[..., 1] < 80) & (rgb[..., 2] < 80)
        if mask.sum() < 50:
            return None
        ys, xs = np.nonzero(mask)
        kp = np.zeros((25, 3), np.float32)
        cx, top, bottom = float(np.median(xs)), float(ys.min()), float(ys.max())
        kp[0] = (cx, top + 0.05 * (bottom - top), 0.9)
        kp[1] = (cx, top + 0.15 * (bottom - top), 0.9)
        kp[8] = (cx, top + 0.5 * (bottom - top), 0.9)
        kp[9] = (cx - 5, top + 0.5 * (bottom - top), 0.9)
        kp[12] = (cx + 5, top + 0.5 * (bottom - top), 0.9)
        return Detection(kp, mask, 0.9)


def write_photo_capture(root, rgb: np.ndarray, frames: int = 2, depth_m: float = 2.0) -> Path:
    """A plain capture under ``root`` whose every colour frame is the photograph ``rgb`` ((H, W, 3)
    uint8) and whose depth is a flat wall ``depth_m`` metres away (registered, uint16 mm PNGs):
    what a real detector must find a person in. No floor is in view, so it imports only with
    ``scene_mode="none"``."""
    root = Path(root)
    h, w = rgb.shape[:2]
    f = 1.2 * w
    intr = {"color": {"fx": f, "fy": f, "cx": w / 2 - 0.5, "cy": h / 2 - 0.5, "width": w, "height": h,
                      "distortion": [0, 0, 0, 0, 0]}, "depth_scale": 0.001}
    (root / "color").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(parents=True, exist_ok=True)
    (root / "intrinsics.json").write_text(json.dumps(intr))
    depth = np.full((h, w), round(depth_m * 1000), np.uint16)
    for i in range(frames):
        assert cv2.imwrite(str(root / "color" / f"{i:04d}.png"), np.ascontiguousarray(rgb[:, :, ::-1]))
        assert cv2.imwrite(str(root / "depth" / f"{i:04d}.png"), depth)
    return root


def record_realsense(cap: PlainCapture, path, color_model: str = "none", color_coeffs=(0, 0, 0, 0, 0)) -> Path:
    """Record the plain capture ``cap`` (registered or not) as a RealSense ROS 2 bag (``.db3``)
    with the SDK's own recorder from a software device: colour rgb8, depth z16 in mm, the
    intrinsics of ``intrinsics.json`` (the colour stream's lens model ``color_model`` with
    ``color_coeffs``, RealSense's order) and the depth-to-colour extrinsics."""
    import time

    import pyrealsense2 as rs

    intr = json.loads((cap.root / "intrinsics.json").read_text())
    color_files = sorted((cap.root / "color").iterdir())
    depth_files = sorted((cap.root / "depth").iterdir())
    first_depth = cv2.imread(str(depth_files[0]), cv2.IMREAD_UNCHANGED)
    dh, dw = first_depth.shape
    c = intr["color"]
    d = intr.get("depth") or {"fx": c["fx"] * dw / c["width"], "fy": c["fy"] * dh / c["height"],
                              "cx": (c["cx"] + 0.5) * dw / c["width"] - 0.5, "cy": (c["cy"] + 0.5) * dh / c["height"] - 0.5,
                              "width": dw, "height": dh}

    def rs_intr(k, model, coeffs):
        i = rs.intrinsics()
        i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = int(k["width"]), int(k["height"]), k["fx"], k["fy"], k["cx"], k["cy"]
        i.model, i.coeffs = getattr(rs.distortion, model), list(coeffs)
        return i

    dev = rs.software_device()
    dsens, csens = dev.add_sensor("Depth"), dev.add_sensor("Color")
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = rs.stream.depth, 0, 0, dw, dh, 30, 2, rs.format.z16
    vs.intrinsics = rs_intr(d, "brown_conrady", [0, 0, 0, 0, 0])
    dprof = dsens.add_video_stream(vs).as_video_stream_profile()
    cs = rs.video_stream()
    cs.type, cs.index, cs.uid, cs.width, cs.height, cs.fps, cs.bpp, cs.fmt = (
        rs.stream.color, 0, 1, int(c["width"]), int(c["height"]), 30, 3, rs.format.rgb8)
    cs.intrinsics = rs_intr(c, color_model, color_coeffs)
    cprof = csens.add_video_stream(cs).as_video_stream_profile()
    T = np.asarray(intr.get("depth_to_color", np.eye(4)), np.float64)
    ex = rs.extrinsics()
    ex.rotation = T[:3, :3].T.reshape(-1).tolist()  # column-major
    ex.translation = T[:3, 3].tolist()
    dprof.register_extrinsics_to(cprof, ex)
    dsens.add_read_only_option(rs.option.depth_units, 0.001)
    path = Path(path)
    rec = rs.recorder(str(path), dev)
    sensors = rec.query_sensors()
    for s, p in zip(sensors, (dprof, cprof)):
        s.open(p)
        s.start(lambda f: None)
    keep = []  # the SDK reads the pixel buffers after on_video_frame returns
    for i, (cf, df) in enumerate(zip(color_files, depth_files)):
        rgb = np.ascontiguousarray(cv2.imread(str(cf))[:, :, ::-1])
        depth = np.ascontiguousarray(cv2.imread(str(df), cv2.IMREAD_UNCHANGED).astype(np.uint16))
        keep += [rgb, depth]
        for sens, prof, pix, bpp in ((dsens, dprof, depth, 2), (csens, cprof, rgb, 3)):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = pix, bpp, bpp * pix.shape[1]
            f.timestamp, f.domain, f.frame_number, f.profile = i * 33.3, rs.timestamp_domain.hardware_clock, i, prof
            sens.on_video_frame(f)
        time.sleep(0.05)
    for s in sensors:
        s.stop()
        s.close()
    del rec, sensors
    return path


def write_record3d(cap: PlainCapture, path) -> Path:
    """The first frame of the registered plain capture ``cap`` as a Record3D ``.r3d`` export (a zip:
    metadata JSON with a column-major K, ``rgbd/0.jpg``, LZFSE float32 depth in metres)."""
    import zipfile

    import lzfse

    meta = {"w": 320, "h": 240, "dw": 160, "dh": 120, "K": cap.color_K.T.reshape(-1).tolist(), "fps": 30}
    path = Path(path)
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("metadata", json.dumps(meta))
        rgb = cv2.imread(str(cap.root / "color" / "0000.png"))
        z.writestr("rgbd/0.jpg", cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_QUALITY, 98])[1].tobytes())
        depth = cv2.imread(str(cap.root / "depth" / "0000.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000
        z.writestr("rgbd/0.depth", lzfse.compress(depth.tobytes()))
    return path
