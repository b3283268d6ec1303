"""When a fit computes its free zones: once per stage that weights the FZ term, reused while the
body's root stays put, and built ahead, on the second core, wherever the next one can be seen
coming.

Rules (config table ``[freezone]``):
* a stage that weights ``fz`` needs a zone around the current root (the pelvis joint, world
  frame, metres); it takes a zone it is handed (the previous stage's, or one built ahead) while
  the root is within ``reuse_within`` metres of that zone's centre, and computes a new one
  otherwise;
* ``prefetch = true``: at every outer step of the stage BEFORE an FZ stage, the zone that stage
  will need is started in a background thread around the current root, unless the one it would
  get (the current stage's, or one already started) is within ``reuse_within`` of the root.
* a warm-started fit's first zone is always the zone around the root of its starting
  parameters (the previous fit's final ones). With ``prefetch`` it is built in the background:
  by the previous fit, as soon as that fit has ended (``fitting.fit_frame_in_sequence(..., next_frame=)``,
  handed on as ``zone``), or, when nothing was handed (the frame before was read back from disk by a
  resumed run), from the fit's start. Either way it is the same zone, so a resumed run fits
  exactly like a clean one: nothing depends on which frames were skipped.
  numpy, scipy and torch release the GIL for their heavy work, so on two cores a zone built
  ahead costs the fit little wall time; the reuse rule is the same as for a previous stage's zone.

The zone itself comes from a ``FreeZoneProvider`` (``core/freezone/geometric.py``); nothing here knows how.
Timings: ``timings["stages"]["<stage>_freezone"]`` for a zone computed in the foreground
(part of that stage's time), ``timings["background"]["<stage>_freezone"]`` for a zone built
ahead and used (seconds of the worker thread, overlapped with earlier work), and
``timings["background_wait"]["<stage>_freezone"]`` the part of those the stage still waited for.
"""
from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import torch

_EXECUTOR: ThreadPoolExecutor | None = None


def _executor() -> ThreadPoolExecutor:
    """One worker thread per process, shared by all fits."""
    global _EXECUTOR
    if _EXECUTOR is None:
        _EXECUTOR = ThreadPoolExecutor(max_workers=1, thread_name_prefix="fz-freezone")
    return _EXECUTOR


@dataclass(eq=False)
class PendingZone:
    """A zone being built in the background for ``frame`` around ``centre`` (3,) world, metres,
    from the body ``vertices`` (V, 3) torch."""

    future: Future
    centre: np.ndarray
    frame: object
    vertices: torch.Tensor | None = None

    def cancel(self) -> None:
        self.future.cancel()  # only stops it if it has not started; a started one just finishes

    def wait(self) -> float:
        """Block until the zone is built (or failed); the seconds waited."""
        t0 = time.perf_counter()
        if not self.future.cancelled():
            self.future.exception()
        return time.perf_counter() - t0

    def zone(self):
        """The zone, or None if building it failed (the caller then builds it in the foreground,
        where the error, if it happens again, is raised as usual)."""
        try:
            return self.future.result()
        except Exception:
            return None


def _compute(provider, centre, frame, prep, vertices):
    with torch.no_grad():  # grad mode is per thread: the worker's must be off as well
        zone = provider.compute(centre, frame, prep, vertices)
    zone.info["centre"] = centre
    return zone


def _near(centre, other_centre, reuse: float) -> bool:
    return other_centre is not None and float(np.linalg.norm(centre - other_centre)) <= reuse


class ZoneSchedule:
    """The free zones of one fit of ``frame``. ``cfg``: the ``FreeZoneConfig``; ``timings``:
    the fit's; ``handed``: a ``PendingZone`` built by the previous frame's fit (or None)."""

    def __init__(self, provider, cfg, frame, prep, timings: dict, handed: PendingZone | None = None,
                 enabled: bool = True):
        self.provider, self.frame, self.prep, self.timings = provider, frame, prep, timings
        self.reuse = cfg.reuse_within
        # a provider that sets torch's (process-wide) thread count must not run beside the fit;
        # a method with no FZ term (enabled False) never builds a zone
        self.ahead_on = enabled and cfg.prefetch and not getattr(provider, "threads", None)
        self.pending = handed if handed is not None and handed.frame is frame else None
        if handed is not None and self.pending is None:
            handed.cancel()

    def _start(self, frame, centre, vertices, old: PendingZone | None) -> PendingZone:
        if old is not None:
            old.cancel()
        vertices = vertices.detach().clone()
        fut = _executor().submit(_compute, self.provider, centre, frame, self.prep, vertices)
        return PendingZone(fut, centre, frame, vertices)

    def start_first(self, root, vertices) -> None:
        """A warm-started fit, before its first stage, with the ``root`` (3,) and ``vertices``
        (V, 3) torch of its starting parameters: keep the zone handed by the previous fit when it
        was built from exactly these, otherwise start that zone now (prefetch only)."""
        if not self.ahead_on:
            return
        root = np.asarray(root, np.float64).reshape(3)
        p = self.pending
        if (p is not None and np.array_equal(p.centre, root) and p.vertices is not None
                and p.vertices.shape == vertices.shape and bool(torch.equal(p.vertices, vertices))):
            return
        self.pending = self._start(self.frame, root, vertices, p)

    def build_next(self, next_frame, root, vertices) -> PendingZone | None:
        """After the fit: start ``next_frame``'s first zone around this fit's final ``root`` (3,)
        and ``vertices`` (V, 3) torch, the zone that frame's warm-started fit begins with
        (prefetch only; else None)."""
        if not self.ahead_on or next_frame is None:
            return None
        return self._start(next_frame, np.asarray(root, np.float64).reshape(3), vertices, None)

    def look_ahead(self, root, vertices, current_zone) -> None:
        """Called at every outer step with the body's ``root`` (3,) and ``vertices`` (V, 3) torch:
        start the zone the next FZ stage will need unless the zone it would get is within
        ``reuse_within`` of ``root``."""
        if not self.ahead_on:
            return
        root = np.asarray(root, np.float64).reshape(3)
        ref = current_zone.info.get("centre") if current_zone is not None else None
        if _near(root, ref, self.reuse) or (self.pending is not None and _near(root, self.pending.centre, self.reuse)):
            return
        self.pending = self._start(self.frame, root, vertices, self.pending)

    def zone_for(self, name: str, root, vertices, carried):
        """The zone for stage ``name`` starting with the body's ``root`` (3,) and ``vertices``
        (V, 3): ``carried`` (the previous stage's, or None) or the one built ahead, if within
        ``reuse_within`` of the root; otherwise a new one, computed now."""
        root = np.asarray(root, np.float64).reshape(3)
        pending, self.pending = self.pending, None
        if carried is not None and _near(root, carried.info.get("centre"), self.reuse):
            if pending is not None:
                pending.cancel()
            return carried
        if pending is not None and _near(root, pending.centre, self.reuse):
            waited = pending.wait()
            zone = pending.zone()
            if zone is not None:
                self.timings.setdefault("background", {})[f"{name}_freezone"] = zone.info.get("seconds", 0.0)
                self.timings.setdefault("background_wait", {})[f"{name}_freezone"] = waited
                return zone
        elif pending is not None:
            pending.cancel()
        zone = _compute(self.provider, root, self.frame, self.prep, vertices)
        self.timings["stages"][f"{name}_freezone"] = zone.info.get("seconds", 0.0)
        return zone

    def close(self) -> None:
        """End of the fit's stages: drop what was built ahead for this frame."""
        if self.pending is not None:
            self.pending.cancel()
            self.pending = None
