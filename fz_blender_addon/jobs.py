"""Long engine work off Blender's main thread: a worker thread, a queue, a cancel flag.

Pure Python (no bpy): a ``Job`` runs ``work(progress, should_stop)`` (an engine task from
``tasks.py``; it must never touch bpy) either in a worker thread (``start``; the main thread
drains ``poll()`` from a timer and builds the Blender data itself) or in the calling thread
(``run_sync``; background mode, where no timer ever fires). Events, in order::

    ("progress", done, total, text)     any number of times
    ("done", result)                    once, on success (also after a cancel: partial result)
    ("error", exception, traceback)     once, on failure

One job at a time runs in the extension (``active()``), so two fits never compete for the CPU;
``cancel_all`` stops it (file load, unregister).
"""
from __future__ import annotations

import queue
import threading
import time
import traceback
from typing import Callable

_lock = threading.Lock()
_active: list = []  # at most one running Job


class JobBusy(RuntimeError):
    """Another job is still running."""


class Job:
    def __init__(self, title: str, work: Callable):
        self.title = title
        self._work = work
        self._events: queue.Queue = queue.Queue()
        self._cancel = threading.Event()
        self._thread: threading.Thread | None = None
        self.started = None
        self.finished = False
        self.last_progress = (0, 0, "")
        self._live = None  # (thread id, callback) while ``run_sync`` runs

    # -- running --------------------------------------------------------------------------
    def _progress(self, done: int, total: int, text: str = "") -> None:
        live = self._live
        if live is not None:  # run_sync: report at once from the running thread, drop others'
            if threading.get_ident() == live[0] and live[1] is not None:
                self.last_progress = (int(done), int(total), str(text))
                live[1](int(done), int(total), str(text))
            return
        self._events.put(("progress", int(done), int(total), str(text)))

    def _run(self) -> None:
        try:
            result = self._work(self._progress, self._cancel.is_set)
        except BaseException as e:  # noqa: BLE001 - reported to the main thread, never lost
            event = ("error", e, traceback.format_exc())
        else:
            event = ("done", result)
        # free the slot before the main thread can see the end, so "busy" is over by then
        self.release()
        self._events.put(event)

    def claim(self) -> None:
        """Become the one running job (``JobBusy`` when another runs); ``start`` and
        ``run_sync`` claim, a main-thread job (a stepped render) claims by hand."""
        self._claim()

    def release(self) -> None:
        with _lock:
            if self in _active:
                _active.remove(self)
        self.finished = True

    def _claim(self) -> None:
        with _lock:
            if _active:
                raise JobBusy(f"FZ Fit is busy with '{_active[0].title}': wait for it or press Esc to cancel it")
            _active.append(self)
        self.started = time.monotonic()

    def start(self) -> "Job":
        """Run in a daemon worker thread; read the events with ``poll``."""
        self._claim()
        self._thread = threading.Thread(target=self._run, name=f"FZ Fit: {self.title}", daemon=True)
        self._thread.start()
        return self

    def run_sync(self, on_progress: Callable | None = None):
        """Run in the calling thread; returns the result or re-raises the work's exception.
        ``on_progress(done, total, text)`` is called as the work reports, at once (so a
        headless run prints "building Anny's cache" before the wait, not after); reports from
        other threads the work starts (a ticker) are dropped: only this thread may touch bpy."""
        self._claim()
        self._live = (threading.get_ident(), on_progress)
        try:
            self._run()
        finally:
            self._live = None
        result, error = None, None
        for ev in self.poll():
            if ev[0] == "done":
                result = ev[1]
            elif ev[0] == "error":
                error = ev[1]
        if error is not None:
            raise error
        return result

    # -- from the main thread ---------------------------------------------------------------
    def poll(self) -> list:
        """Every event queued since the last call (never blocks)."""
        out = []
        while True:
            try:
                ev = self._events.get_nowait()
            except queue.Empty:
                return out
            if ev[0] == "progress":
                self.last_progress = ev[1:]
            out.append(ev)

    def cancel(self) -> None:
        """Ask the work to stop at its next check (between frames)."""
        self._cancel.set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the worker thread; True when it has ended."""
        if self._thread is not None:
            self._thread.join(timeout)
            return not self._thread.is_alive()
        return True


def active() -> Job | None:
    """The running job, or None."""
    with _lock:
        return _active[0] if _active else None


def busy() -> bool:
    return active() is not None


def cancel_all(wait: float = 0.0) -> None:
    """Cancel the running job (and wait up to ``wait`` seconds for its thread to end)."""
    job = active()
    if job is not None:
        job.cancel()
        if wait:
            job.join(wait)
