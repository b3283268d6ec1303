"""Fitting the frames of a recording, one after another: the loop every front end shares.

``fit_recording`` yields one ``FrameOutcome`` per selected frame: fitted, skipped (already done
and ``resume``), or failed (cannot be loaded, or nothing to fit, or not finite). It never raises
for a bad frame. Consecutive frames warm-start from the previous fit. With ``out`` it writes
each result in PROX's layout (``core.data.writer``) as soon as it is ready, so an interrupted
batch loses nothing and ``resume`` goes on where it stopped. Used by ``fz fit``, by the
Blender operators and by ``batch_fit.py``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import torch

from .config_schema import MethodConfig
from .fitting import FitResult

REPORTED_FLAGS = ("diverged", "outside_scene", "no_2d", "no_depth", "no_keypoints", "empty_scan")


@dataclass
class FrameOutcome:
    """What happened to one frame. status: 'fitted', 'skipped' or 'failed'."""

    name: str
    status: str
    result: FitResult | None = None  # when fitted
    message: str = ""
    warm: bool = False
    flags: list = field(default_factory=list)


def frame_record(result, method: str, recording: str, frame: str, warm: bool) -> dict:
    """The per-frame metrics JSON of a fit result."""
    return {"method": method, "recording": recording, "frame": frame, "status": result.status,
            "flags": result.flags, "metrics": result.metrics, "timings": result.timings, "warm_started": warm,
            "body25_world": result.body25.tolist(), "stages": result.stages}


def write_failed(out: Path, recording: str, frame: str, method: str, reason: str, flags) -> None:
    """A failed frame leaves only its metrics JSON (``status: failed``), so ``resume`` retries it."""
    from ..data import atomic_write_json
    from ..data.writer import fit_paths

    atomic_write_json(fit_paths(out, recording, frame)["metrics"],
                      {"method": method, "recording": recording, "frame": frame, "status": "failed",
                       "flags": list(flags), "reason": reason})


def already_done(out, recording: str, names: list[str]) -> list[str]:
    from ..data import is_done

    return [n for n in names if out is not None and is_done(out, recording, n)]


def _read_params(out: Path, recording: str, name: str):
    from ..data import read_fit
    from ..errors import FZError

    try:
        fit = read_fit(Path(out) / recording / "results" / name)
    except FZError:
        return None
    return {k: torch.as_tensor(np.asarray(v, np.float32)).reshape(1, -1) for k, v in fit.get("model_params", {}).items()}


def fit_recording(ds, recording: str, names: list[str], cfg: MethodConfig, model, out=None, resume: bool = False,
                  overwrite: bool = False, warm_start: bool = True, prep=None,
                  should_stop: Callable[[], bool] | None = None) -> Iterator[FrameOutcome]:
    """Fit ``names`` (frames of ``recording`` in ``ds``, a ``ProxDataset``) with method config ``cfg``.

    out: the method's output folder, or None to keep results in memory only.
    prep: a ``ScenePrep`` (default: prepared here, cached per scene).
    should_stop: polled between frames; True ends the loop (e.g. the user pressed ESC).
    """
    from ..data import is_done, write_fit
    from ..errors import FitError, FZError
    from .fitting import fit_frame_in_sequence
    from .scene_prep import prepare_scene

    method = cfg.method
    if prep is None:
        scene = ds.load_scene(ds.scene_name(recording))
        prep = prepare_scene(scene, calibration=ds.calibration(), sdf_dim=cfg.scene.sdf_dim)
    max_gap = cfg.warm_start.max_gap
    all_frames = ds.frames(recording)
    skip = (lambda n: out is not None and resume and is_done(out, recording, n))
    ahead: dict = {}   # name -> Frame or its load error: the next frame is loaded one fit early

    def load(n):
        try:
            return ds.load_frame(recording, n, with_color=False)
        except (FZError, OSError) as exc:
            return exc

    prev_params, prev_index, zone = None, None, None
    for k, name in enumerate(names):
        if should_stop is not None and should_stop():
            return
        if skip(name):
            prev_params = _read_params(out, recording, name)
            prev_index = all_frames.index(name)
            yield FrameOutcome(name, "skipped", message="already fitted")
            continue
        frame = ahead.pop(name) if name in ahead else load(name)
        if isinstance(frame, Exception):
            exc = frame
            if out is not None:
                write_failed(out, recording, name, method, f"cannot load the frame: {exc}", ["load_error"])
            prev_params = None
            yield FrameOutcome(name, "failed", message=f"cannot load the frame: {exc}", flags=["load_error"])
            continue
        warm = (warm_start and prev_params is not None and prev_index is not None
                and 0 < frame.index - prev_index <= max_gap)
        # the frame after this one, if it will warm-start from this fit: its first free zone can
        # be built during this fit's last stage (``fit_frame_in_sequence(next_frame=)``)
        nxt = None
        if warm_start and k + 1 < len(names) and not skip(names[k + 1]):
            if names[k + 1] not in ahead:
                ahead[names[k + 1]] = load(names[k + 1])
            nxt = ahead[names[k + 1]]
            if isinstance(nxt, Exception) or not 0 < nxt.index - frame.index <= max_gap:
                nxt = None
        result, zone = fit_frame_in_sequence(frame, prep, model, cfg, init=prev_params if warm else None,
                                             next_frame=nxt, zone=zone if warm else None)
        if result.status != "ok":
            reason = "nothing to fit (no keypoints and no depth points)" if "failed" in result.flags else "fit failed"
            if out is not None:
                write_failed(out, recording, name, method, reason, result.flags)
            prev_params = None
            yield FrameOutcome(name, "failed", result, reason, warm, list(result.flags))
            continue
        if out is not None:
            try:
                write_fit(out, recording, name, result.params, result.vertices, model.faces.numpy(),
                          frame_record(result, method, recording, name, warm), model.name,
                          overwrite=overwrite or resume)
            except FitError as exc:
                write_failed(out, recording, name, method, str(exc), result.flags + ["non_finite"])
                prev_params = None
                yield FrameOutcome(name, "failed", result, f"not written: {exc}", warm, result.flags + ["non_finite"])
                continue
        prev_params = None if "diverged" in result.flags else result.torch_params()
        prev_index = frame.index
        bad = [f for f in result.flags if f in REPORTED_FLAGS]
        yield FrameOutcome(name, "fitted", result, f"flagged {', '.join(bad)}" if bad else "", warm, list(result.flags))
