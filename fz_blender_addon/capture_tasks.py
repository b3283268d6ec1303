"""The engine work behind Import Capture, as a plain function of a plain request: no bpy here.

``capture_import_work(request)`` returns a ``work(progress, should_stop)`` callable for a
``jobs.Job``: ``fz capture import`` (``core.capture.importer``) in a worker thread, reporting
each frame and stopping between frames when asked (nothing is written then)."""
from __future__ import annotations

import os
from dataclasses import dataclass


@dataclass
class CaptureRequest:
    """source: the capture folder (or a ``CAPTURE_FILES`` file); out: the dataset folder to write
    ('' = ``<source>_fz`` beside it); scene_mode: capture | mesh | none; scene_mesh: a mesh path
    for 'mesh'; overwrite."""

    source: str
    out: str = ""
    scene_mode: str = "capture"
    scene_mesh: str = ""
    detector: str = "mediapipe"
    overwrite: bool = False


CAPTURE_FILES = (".r3d", ".bag", ".db3")   # Record3D exports, RealSense recordings


def default_out(source: str) -> str:
    """``<source>_fz`` beside the capture folder or file (a file's extension left out)."""
    src = os.path.normpath(os.path.abspath(source))
    stem, ext = os.path.splitext(src)
    return (stem if ext.lower() in CAPTURE_FILES else src) + "_fz"


def pick_source(directory: str, filepath: str) -> str:
    """The capture the file browser chose: ``filepath`` when it names a capture file
    (``CAPTURE_FILES``), else the folder ``directory``."""
    f = filepath.strip()
    if f and os.path.splitext(f)[1].lower() in CAPTURE_FILES and os.path.isfile(f):
        return f
    return directory.strip()


def capture_import_work(req: CaptureRequest):
    from ..core.capture.choose_detector import load_detector
    from ..core.capture.importer import import_capture
    from ..core.errors import ParameterError

    if not req.source.strip():
        raise ParameterError("Import Capture: choose the capture folder (color/, depth/, intrinsics.json) "
                             "or a .r3d / .bag / .db3 file")
    out = req.out.strip() or default_out(req.source)

    def work(progress, should_stop):
        progress(0, 0, "loading the person detector")
        detector = load_detector(req.detector)
        return import_capture(req.source, out, detector, scene_mode=req.scene_mode,
                              scene_mesh=req.scene_mesh or None, overwrite=req.overwrite,
                              progress=progress, should_stop=should_stop)
    return work
