"""Helpers the operators share: opening the scene's dataset, turning exceptions into reports.

The engine (``core``) is imported lazily, when an operator runs: enabling the extension stays
fast and a missing dependency becomes an error report instead of a failed registration.
"""
from __future__ import annotations

import traceback

from .datasets import abspath, open_dataset, open_dataset_quiet, output_path  # noqa: F401 - the operators use them from here
from .properties import scene_props


def require_recording(props) -> str:
    """The recording named in the scene settings; ``ParameterError`` when empty."""
    from ..core.errors import ParameterError

    rec = props.recording.strip()
    if not rec:
        raise ParameterError("set the recording in the FZ Fit panel")
    return rec


def run_reporting(operator, work) -> set[str]:
    """Run ``work()`` (returns an operator result set); any exception becomes an error report
    on ``operator`` and ``{'CANCELLED'}``. Engine errors (``FZError``) carry their own message,
    which names the offending file or value."""
    try:
        from ..core.errors import FZError
    except Exception as e:  # the engine itself cannot be imported
        traceback.print_exc()
        operator.report({"ERROR"}, f"FZ Fit: cannot load the engine ({type(e).__name__}: {e})")
        return {"CANCELLED"}
    from .jobs import JobBusy

    try:
        return work()
    except (FZError, JobBusy) as e:
        operator.report({"ERROR"}, str(e))
    except OSError as e:
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        operator.report({"ERROR"}, f"{where}{e.strerror or e}")
    except ImportError as e:
        traceback.print_exc()
        operator.report({"ERROR"}, f"FZ Fit: a dependency is missing ({e})")
    except Exception as e:
        traceback.print_exc()
        operator.report({"ERROR"}, f"FZ Fit internal error ({type(e).__name__}: {e}); details in the system console")
    return {"CANCELLED"}


def object_mode_poll(context) -> bool:
    """True when there is a scene and Blender is in Object mode (imports add objects)."""
    return context.scene is not None and context.mode == "OBJECT"


def frame_target(context, override: str = ""):
    """``(props, dataset, recording, frame name)``: what an operator that works on one frame
    (Fit Body, Compare Methods, Compute Regions, Render Figure) works on, from the scene
    settings; the frame as ``current_frame_name`` picks it. Raises the engine's ``FZError``."""
    props = scene_props(context)
    ds = open_dataset(props.data_root)
    rec = require_recording(props)
    ds.recording_dir(rec)
    return props, ds, rec, current_frame_name(ds, rec, context.scene, override)


def current_frame_name(ds, recording: str, scene, override: str = "") -> str:
    """The recording frame an operator works on: ``override`` (a frame name or an index of
    the sorted frame list) when given, else the one shown at the scene's current frame (Blender
    frame ``n`` is frame index ``n - 1``, as fitted bodies are keyed). ``ParameterError`` when
    the current frame lies outside the recording."""
    from ..core.errors import ParameterError

    names = ds.frames(recording)
    if not names:
        raise ParameterError(f"recording {recording} has no frames")
    if override and override.strip():
        picked = ds.select(recording, override.strip())
        if len(picked) != 1:
            raise ParameterError(f"frame '{override}': expected one frame, the selection has {len(picked)}")
        return picked[0]
    i = int(scene.frame_current) - 1
    if not 0 <= i < len(names):
        raise ParameterError(f"the current frame ({scene.frame_current}) is outside recording {recording}, "
                             f"whose {len(names)} frame(s) are Blender frames 1..{len(names)}: "
                             "move the time cursor onto one")
    return names[i]
