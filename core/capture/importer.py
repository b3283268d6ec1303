"""``import_capture``: a plain capture folder (``core.capture.layout``) -> a PROX-layout dataset
that every ``fz`` command and the Blender add-on read.

Written under OUT (all at once: the import is built in a hidden folder beside OUT and renamed
into place at the end, so a failed or cancelled import leaves nothing)::

    calibration/{Color,IR}.json                  the capture's cameras resampled to 1920x1080 / 512x424
    recordings/<Scene>_<NNNNN>_<NN>/{Color/*.jpg, Depth/*.png, BodyIndexColor/*.png}   mirrored like PROX
    keypoints/<rec>/<frame>_keypoints.json       the detector's BODY_25 (OpenPose JSON)
    keypoints_preview/<rec>/keypoints_<N>.jpg    each frame with its keypoints drawn (``keypoint_preview``)
    cam2world/<Scene>.json                       colour camera -> world (z up, floor at z = 0)
    scenes/<Scene>.ply                           the room, world frame
    capture.json                                 what was done: frames imported and failed (why), room, timings

A frame in which the detector finds nobody is reported and left out; the others are imported.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..data.atomic import atomic_write_bytes, atomic_write_json
from ..data.file_bytes import encode_jpg, encode_ply, encode_png
from ..data.prox import read_mesh_file
from ..data.types import CameraIntrinsics
from ..errors import FZError, InputFileError, ParameterError
from . import layout, resample, room
from .detector import PersonDetector, mask_png, openpose_doc
from .keypoint_preview import PREVIEW_DIR, preview_jpg, preview_name
from .mask_refine import refine_mask

DEPTH_UNITS_PER_METRE = 8000.0  # the PROX depth PNG: metres = value / 8 / 1000
SCENE_MODES = ("capture", "mesh", "none")
_SCENE_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9]*$")


class ImportCancelled(FZError):
    """``should_stop`` asked to stop; nothing was written."""


@dataclass
class ImportReport:
    """What an import did. out: the dataset folder; recording: its recording name; frames: the
    imported frame names; failed: {source stem: reason}; scene_mode; floor (dict or None);
    alignment (dict or None, mesh mode); depth_clipped: depth pixels beyond 8.19 m dropped;
    seconds: {step: seconds}; notes: lines for the user."""

    out: Path
    recording: str
    scene: str
    frames: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    scene_mode: str = "capture"
    floor: dict | None = None
    alignment: dict | None = None
    depth_clipped: int = 0
    seconds: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def as_json(self) -> dict:
        return {"recording": self.recording, "scene": self.scene, "frames": self.frames, "failed": self.failed,
                "scene_mode": self.scene_mode, "floor": self.floor, "alignment": self.alignment,
                "depth_clipped_pixels": self.depth_clipped,
                "seconds": {k: round(v, 3) for k, v in self.seconds.items()}, "notes": self.notes}


def _depth_camera(intr: layout.CaptureIntrinsics, depth_shape: tuple[int, int], first_depth: Path) -> CameraIntrinsics:
    """The depth camera: ``depth`` of intrinsics.json, or the colour camera at the depth size."""
    h, w = depth_shape
    if intr.depth is not None:
        if (intr.depth.width, intr.depth.height) != (w, h):
            raise InputFileError(first_depth, f"depth image is {w}x{h}, intrinsics.json's 'depth' says "
                                              f"{intr.depth.width}x{intr.depth.height}")
        return intr.depth
    c = intr.color
    if abs(w / h - c.width / c.height) > 0.01:
        raise InputFileError(first_depth, f"depth image is {w}x{h} but the colour camera is {c.width}x{c.height} "
                                          "and intrinsics.json has no 'depth' camera: a depth image not "
                                          "registered to colour needs 'depth' and 'depth_to_color'")
    return layout.scaled_to(c, w, h)


def check_names(scene: str, recording: str | None) -> str:
    """The recording name (``<scene>_00001_01`` by default); ``ParameterError`` on a bad name."""
    if not _SCENE_NAME.match(scene):
        raise ParameterError(f"scene name '{scene}' must be letters and digits, starting with a letter")
    rec = recording or f"{scene}_00001_01"
    if not re.match(rf"^{re.escape(scene)}_\d+_\d+$", rec):
        raise ParameterError(f"recording name '{rec}' must be <scene>_<subject digits>_<sequence digits>, "
                             f"e.g. {scene}_00001_01")
    return rec


def _unpacker(src: Path):
    """The function that turns the capture file ``src`` into a plain folder, or None for a folder."""
    if not src.is_file():
        return None
    suffix = src.suffix.lower()
    if suffix == ".r3d":
        from .record3d import r3d_to_plain

        return r3d_to_plain
    if suffix in (".bag", ".db3"):
        from .realsense import realsense_to_plain

        return realsense_to_plain
    return None


def import_capture(src, out, detector: PersonDetector, scene: str = "Capture", recording: str | None = None,
                   scene_mode: str = "capture", scene_mesh=None, overwrite: bool = False,
                   progress: Callable[[int, int, str], None] | None = None,
                   should_stop: Callable[[], bool] | None = None, mesh_stride: int = 2,
                   refine: bool = True) -> ImportReport:
    """Import the capture folder ``src`` (or a Record3D ``.r3d`` file, or a RealSense ``.bag`` /
    ``.db3`` recording) into a new PROX-layout dataset ``out``.

    detector: finds the person (``core.capture.detector``). scene_mode: ``"capture"`` (the room
    from the capture's own depth), ``"mesh"`` (``scene_mesh``, a .ply / .obj in metres, z up,
    aligned by ICP) or ``"none"`` (only a floor slab: SMPLify-D fits; PROX-D and FZ-TSV would see
    no furniture). refine: cut the detector's mask at depth edges (``mask_refine``).
    progress(i, n, message) after each frame; should_stop() polled between frames.
    ``out`` must not exist or be empty unless ``overwrite``. Errors name the file or key.
    """
    src, out = Path(src), Path(out)
    if scene_mode not in SCENE_MODES:
        raise ParameterError(f"scene mode '{scene_mode}' is not one of {', '.join(SCENE_MODES)}")
    if scene_mode == "mesh" and scene_mesh is None:
        raise ParameterError("scene mode 'mesh' needs a mesh file (--scene-mesh)")
    rec = check_names(scene, recording)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise FZError(f"{out}: output folder is not empty (pass --overwrite to replace it)")
    unpack = _unpacker(src)
    if unpack is not None:  # Record3D / RealSense: unpacked into a plain folder beside OUT, then imported
        out.parent.mkdir(parents=True, exist_ok=True)
        unpacked = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.unpack-"))
        try:
            unpack(src, unpacked)
            report = import_capture(unpacked, out, detector, scene, recording, scene_mode, scene_mesh, overwrite,
                                    progress, should_stop, mesh_stride, refine)
        finally:
            shutil.rmtree(unpacked, ignore_errors=True)
        return report
    if not src.is_dir():
        raise InputFileError(src, "capture folder not found (a folder with color/, depth/, intrinsics.json, "
                                  "a Record3D .r3d file or a RealSense .bag / .db3 recording)")
    mesh = read_mesh_file(scene_mesh) if scene_mode == "mesh" else None
    intr = layout.read_intrinsics(src / "intrinsics.json")
    pairs = layout.pair_frames(src)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.importing-"))
    try:
        report = _import(src, tmp, out, intr, pairs, detector, scene, rec, scene_mode, scene_mesh, mesh,
                         progress, should_stop, mesh_stride, refine)
        if out.exists():
            shutil.rmtree(out) if out.is_dir() else out.unlink()
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return report


def _import(src, tmp, out, intr, pairs, detector, scene, rec, scene_mode, scene_mesh, mesh, progress,
            should_stop, mesh_stride, refine) -> ImportReport:
    t0 = time.perf_counter()
    report = ImportReport(out=out, recording=rec, scene=scene, scene_mode=scene_mode)
    first_depth = layout.read_depth(pairs[0][1], None, intr.depth_scale)
    depth_cam = _depth_camera(intr, (first_depth.shape[0], first_depth.shape[1]), pairs[0][1])
    cres, dres = resample.color_resampler(intr.color), resample.depth_resampler(depth_cam)
    color_json, ir_json = resample.calibration_dicts(cres.dst, dres.dst, intr.depth_to_color)
    atomic_write_json(tmp / "calibration" / "Color.json", color_json)
    atomic_write_json(tmp / "calibration" / "IR.json", ir_json)
    far = room.FarDepth((dres.dst.height, dres.dst.width))
    first_room: np.ndarray | None = None
    rdir = tmp / "recordings" / rec
    t = {"read": 0.0, "detect": 0.0, "convert": 0.0, "write": 0.0}
    n = len(pairs)
    for i, (cpath, dpath) in enumerate(pairs):
        if should_stop is not None and should_stop():
            raise ImportCancelled(f"import of {src} cancelled after {i} of {n} frames; nothing was written")
        a = time.perf_counter()
        rgb = layout.read_color(cpath, intr.color)
        depth = layout.read_depth(dpath, (depth_cam.width, depth_cam.height), intr.depth_scale)
        b = time.perf_counter()
        rgb_out, depth_out = cres.color(rgb), dres.depth(depth)
        c = time.perf_counter()
        det = detector.detect(rgb_out)
        d = time.perf_counter()
        person = None
        if det is None:
            report.failed[cpath.stem] = f"no person found by the {detector.name} detector"
        else:
            if refine:
                det.mask = refine_mask(det, depth_out, dres.dst, intr.depth_to_color, cres.dst)
            person = room.person_in_depth(depth_out, dres.dst, intr.depth_to_color, det.mask, cres.dst)
        far.add(depth_out, person)
        if first_room is None:
            keep = (depth_out > 0) & (~person if person is not None else True)
            first_room = room.depth_points(depth_out, dres.dst)[keep]
        e = time.perf_counter()
        if det is not None:
            name = f"frame_{i + 1:05d}"
            raw = np.round(depth_out.astype(np.float64) * DEPTH_UNITS_PER_METRE)
            report.depth_clipped += int(np.count_nonzero(raw > 65535))
            raw = np.where(raw > 65535, 0, raw).astype(np.uint16)
            atomic_write_bytes(rdir / "Color" / f"{name}.jpg", encode_jpg(cv2.flip(rgb_out[:, :, ::-1], 1), 95))
            atomic_write_bytes(rdir / "Depth" / f"{name}.png", encode_png(cv2.flip(raw, 1)))
            atomic_write_bytes(rdir / "BodyIndexColor" / f"{name}.png", encode_png(cv2.flip(mask_png(det.mask), 1)))
            atomic_write_json(tmp / "keypoints" / rec / f"{name}_keypoints.json", openpose_doc(det.keypoints))
            atomic_write_bytes(tmp / PREVIEW_DIR / rec / preview_name(len(report.frames)),
                               preview_jpg(rgb_out, det.keypoints))
            report.frames.append(name)
        f = time.perf_counter()
        t["read"] += b - a
        t["convert"] += (c - b) + (e - d)
        t["detect"] += d - c
        t["write"] += f - e
        if progress is not None:
            progress(i + 1, n, f"frame {i + 1}/{n}" + (f": {report.failed[cpath.stem]}" if det is None else ""))
    if not report.frames:
        raise FZError(f"{src}: the {detector.name} detector found nobody in any of the {n} frames")
    report.seconds.update(t)
    a = time.perf_counter()
    _room(tmp, report, scene, scene_mode, scene_mesh, mesh, far, first_room, dres.dst, intr.depth_to_color, mesh_stride)
    report.seconds["room"] = time.perf_counter() - a
    report.seconds["total"] = time.perf_counter() - t0
    if report.failed:
        report.notes.append(f"{len(report.failed)} of {n} frames left out (no person found): "
                            + ", ".join(sorted(report.failed)))
    if report.depth_clipped:
        report.notes.append(f"{report.depth_clipped} depth pixels beyond 8.19 m were dropped (PROX's depth PNG range)")
    atomic_write_json(tmp / "capture.json", {"source": str(src), "detector": detector.name, **report.as_json()})
    return report


def _room(tmp, report, scene, scene_mode, scene_mesh, mesh, far, first_room, depth_cam, depth_to_color, stride):
    """The room, the floor and cam2world (colour camera -> world)."""
    room_cam = room.to_frame(room.depth_points(far.depth, depth_cam)[far.depth > 0], depth_to_color)
    try:
        floor = room.find_floor(room_cam)
        report.floor = {"camera_height_m": round(floor.offset, 4), "normal_in_camera": floor.normal.round(5).tolist(),
                        "inliers": floor.inliers, "points": floor.points, "rms_m": round(floor.rms, 4)}
    except FZError as e:
        if scene_mode != "none":
            raise FZError(f"{e}; a room needs its floor in view (or use --scene none)") from None
        floor = None
        report.notes.append(f"{e}: the world frame is the camera's, turned so that its -y is up")
    cam2world = room.cam2world_from_floor(floor) if floor is not None else room.upright_cam2world()
    if scene_mode == "capture":
        v, f = room.depth_mesh(far.depth, depth_cam, stride=stride)
        v = room.to_frame(room.to_frame(v, depth_to_color), cam2world).astype(np.float32)
    elif scene_mode == "mesh":
        from .align import align_mesh

        pts = room.to_frame(first_room, depth_to_color)
        al = align_mesh(scene_mesh, mesh[0], mesh[1], pts, floor)
        cam2world = al.cam2world
        v, f = mesh
        report.alignment = {"mesh": str(scene_mesh), "rms_m": round(al.rms, 4),
                            "inlier_fraction": round(al.inlier_fraction, 4), "points": al.points}
        report.notes.append(f"scene mesh aligned: {al.inlier_fraction:.0%} of the room points within 10 cm, "
                            f"rms {al.rms * 100:.1f} cm")
    else:
        v, f = room.floor_quad(cam2world)
        report.notes.append("no room (--scene none): the scene is only a floor slab, so fit with --method "
                            "smplify-d; PROX-D and FZ-TSV need the room's furniture to mean anything")
    atomic_write_bytes(tmp / "scenes" / f"{scene}.ply", encode_ply(v, f))
    atomic_write_json(tmp / "cam2world" / f"{scene}.json", cam2world.tolist())


def read_report(out) -> dict:
    """``capture.json`` of an imported dataset."""
    return json.loads((Path(out) / "capture.json").read_text())
