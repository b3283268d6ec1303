"""Fitting the frames of a recording, one after another: the loop every front end shares.

``fit_recording`` yields one ``FrameOutcome`` per selected frame: fitted, skipped (already done
and ``resume``), or failed (cannot be loaded, or nothing to fit, or not finite). It never raises
for a bad frame. Consecutive frames warm-start from the previous fit. With ``out`` it writes
each result in PROX's layout (``core.data.writer``) as soon as it is ready, so an interrupted
batch loses nothing and ``resume`` goes on where it stopped. Used by ``fz fit``, by the
Blender operators and by ``batch_fit.py``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import torch

from .config_schema import MethodConfig
from .fitting import FitResult
from .zone_schedule import PendingZone

log = logging.getLogger(__name__)

REPORTED_FLAGS = ("implausible", "unsupported", "diverged", "outside_scene", "no_2d", "no_depth", "no_keypoints",
                  "empty_scan", "full_mask", "keypoints_mirrored", "limbs_swapped",
                  "ambiguous_person", "other_person")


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
            "body25_world": result.body25.tolist(), "stages": result.stages,
            "diagnostics": result.diagnostics}


def write_failed(out: Path, recording: str, frame: str, method: str, reason: str, flags,
                 detail: str | None = None) -> None:
    """A failed frame leaves only its metrics JSON (``status: failed``), so ``resume`` retries it.
    Its old pkl and ply, if any (``--overwrite`` of a fitted frame), are removed first: a failed
    refit never leaves a stale result beside the failed JSON. ``detail``: a traceback, kept in
    the JSON."""
    from ..data import atomic_write_json, remove_fit
    from ..data.writer import fit_paths

    remove_fit(out, recording, frame, keep_metrics=True)
    record = {"method": method, "recording": recording, "frame": frame, "status": "failed",
              "flags": list(flags), "reason": reason}
    if detail:
        record["traceback"] = detail
    atomic_write_json(fit_paths(out, recording, frame)["metrics"], record)


def already_done(out, recording: str, names: list[str]) -> list[str]:
    from ..data import is_done

    return [n for n in names if out is not None and is_done(out, recording, n)]


def _read_params(out: Path, recording: str, name: str):
    """The parameters a skipped (already fitted) frame hands the next frame as its warm start,
    exactly as a clean run hands them: None when the fit diverged (a clean run does not
    warm-start from it). Read without running code (``read_fit_params``); a pkl that is not a
    results file raises ``NotAResultsFile`` naming it."""
    from ..data import read_fit_params
    from ..data.calibration import read_json
    from ..data.writer import fit_paths

    params = read_fit_params(Path(out) / recording / "results" / name)
    record = read_json(fit_paths(out, recording, name)["metrics"], max_bytes=16 * 1024 * 1024)
    flags = record.get("flags") if isinstance(record, dict) else None
    if isinstance(flags, list) and "diverged" in flags:
        return None
    return {k: torch.as_tensor(v) for k, v in params.items()}


def _reason(exc: BaseException, what: str) -> tuple[str, str | None]:
    """A failed frame's one-line reason and, for an error that is not an ``FZError`` (a bug or
    an input nobody foresaw), its traceback, which goes to the log, not the screen."""
    import traceback

    from ..errors import FZError

    if isinstance(exc, FZError):
        return f"{what}: {exc}", None
    text = str(exc).splitlines()[0][:300] if str(exc) else ""
    return f"{what}: {type(exc).__name__}" + (f": {text}" if text else ""), \
        "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))


def _drop(zone) -> None:
    """Cancel a zone built ahead that nobody will use (``zone_schedule.PendingZone`` or None)."""
    cancel = getattr(zone, "cancel", None)
    if cancel is not None:
        cancel()


def fit_recording(ds, recording: str, names: list[str], cfg: MethodConfig, model, out=None, resume: bool = False,
                  overwrite: bool = False, warm_start: bool = True, prep=None,
                  should_stop: Callable[[], bool] | None = None) -> Iterator[FrameOutcome]:
    """Fit ``names`` (frames of ``recording`` in ``ds``, a ``ProxDataset``) with method config ``cfg``.

    out: the method's output folder, or None to keep results in memory only.
    resume: skip frames that hold a complete fit (``is_done``). overwrite: replace them. Neither:
    a frame that holds a complete fit is reported failed and left as it is (front ends refuse
    that case before fitting); a failed frame's JSON or an interrupted write's leftovers are
    replaced in every mode.
    prep: a ``ScenePrep`` (default: prepared here, cached per scene).
    should_stop: polled between frames; True ends the loop (e.g. the user pressed ESC).
    Any error while loading, fitting or writing one frame (``FZError`` or not) makes that frame
    failed with its reason; the traceback of an unexpected one goes to the log (and the failed
    JSON), and the batch goes on. A resumed run fits every frame exactly as a clean run does.
    """
    from ..data import is_done, write_fit
    from ..data.writer import ResultExists
    from ..errors import FitError, FZError
    from . import fitting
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
        except Exception as exc:  # any error of one frame's files fails that frame only
            return exc

    def failed(name, reason, flags, detail=None, result=None, warm=False, write=True):
        if detail:
            log.info("%s/%s: %s\n%s", recording, name, reason, detail)
        if out is not None and write:
            try:
                write_failed(out, recording, name, method, reason, flags, detail)
            except Exception as exc:  # noqa: BLE001 - the outcome below still reports the frame
                log.warning("%s/%s: cannot record the failure: %s", recording, name, exc)
        return FrameOutcome(name, "failed", result, reason, warm, list(flags))

    prev_params, prev_index = None, None
    zone: PendingZone | None = None
    for k, name in enumerate(names):
        if should_stop is not None and should_stop():
            return
        handed, zone = zone, None  # the first free zone the previous fit built for this frame
        if skip(name):
            _drop(handed)
            prev_index = all_frames.index(name)
            try:
                prev_params = _read_params(out, recording, name)
            except FZError as exc:  # e.g. a planted pkl: reported, never run, left as it is
                prev_params = None
                yield failed(name, f"cannot resume from it: {exc}", ["bad_result"], write=False)
                continue
            yield FrameOutcome(name, "skipped", message="already fitted")
            continue
        frame = ahead.pop(name) if name in ahead else load(name)
        if isinstance(frame, Exception):
            _drop(handed)
            reason, detail = _reason(frame, "cannot load the frame")
            prev_params = None
            yield failed(name, reason, ["load_error"], detail)
            continue
        warm = (warm_start and prev_params is not None and prev_index is not None
                and 0 < frame.index - prev_index <= max_gap)
        if not warm:
            _drop(handed)
            handed = None
        # the frame after this one, if it will warm-start from this fit: its first free zone is
        # built from this fit's final body as soon as the fit ends
        # (``fitting.fit_frame_in_sequence(next_frame=)``)
        nxt = None
        try:
            if warm_start and k + 1 < len(names) and not skip(names[k + 1]):
                if names[k + 1] not in ahead:
                    ahead[names[k + 1]] = load(names[k + 1])
                nxt = ahead[names[k + 1]]
                if isinstance(nxt, Exception) or not 0 < nxt.index - frame.index <= max_gap:
                    nxt = None
            result, zone = fitting.fit_frame_in_sequence(frame, prep, model, cfg, init=prev_params if warm else None,
                                                         next_frame=nxt, zone=handed)
        except Exception as exc:  # noqa: BLE001 - one frame's failure must not end the batch
            reason, detail = _reason(exc, "fit failed")
            prev_params = None
            yield failed(name, reason, ["error"], detail, warm=warm)
            continue
        if result.status != "ok" or "diverged" in result.flags:
            _drop(zone)  # the next frame will not warm-start from this fit
            zone = None
        if result.status != "ok":
            reason = "nothing to fit (no keypoints and no depth points)" if "failed" in result.flags else "fit failed"
            prev_params = None
            yield failed(name, reason, result.flags, result=result, warm=warm)
            continue
        if out is not None:
            try:
                write_fit(out, recording, name, result.params, result.vertices, model.faces.numpy(),
                          frame_record(result, method, recording, name, warm), model.name,
                          overwrite=overwrite or resume)
            except ResultExists as exc:  # appeared since the run's pre-check: not ours to replace
                _drop(zone)
                prev_params, zone = None, None
                yield failed(name, f"not written: {exc}", result.flags, result=result, warm=warm, write=False)
                continue
            except FitError as exc:
                _drop(zone)
                prev_params, zone = None, None
                yield failed(name, str(exc), result.flags + ["non_finite"], result=result, warm=warm)
                continue
            except Exception as exc:  # noqa: BLE001 - e.g. a full disk: this frame fails, the next may not
                reason, detail = _reason(exc, "not written")
                _drop(zone)
                prev_params, zone = None, None
                yield failed(name, reason, result.flags + ["write_error"], detail, result=result, warm=warm)
                continue
        prev_params = None if "diverged" in result.flags else result.torch_params()
        prev_index = frame.index
        bad = [f for f in result.flags if f in REPORTED_FLAGS]
        yield FrameOutcome(name, "fitted", result, f"flagged {', '.join(bad)}" if bad else "", warm, list(result.flags))
