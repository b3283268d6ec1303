"""Running long work from an operator without freezing Blender.

``JobOperator`` (a mixin for ``bpy.types.Operator`` subclasses) runs either

* a ``jobs.Job`` (``make_job`` returns ``(title, work)``: engine work in a worker thread that
  never touches bpy), or
* a main-thread generator (``make_steps`` returns an iterator yielding ``(done, total, text)``
  after each short step, returning its result: e.g. one Cycles render per step),

and then calls ``finish(context, result)`` on the main thread to build the Blender data.

Invoked from the interface (a panel button), it is modal: a window timer drains the job's
queue (or runs the next step), the status bar shows the progress
(``window_manager.progress_*`` plus a status / header text), every other event passes through
(the interface stays usable) and Esc cancels. ``execute`` (scripts) and background mode
(``bpy.app.background``, also true for the bpy module, where no timer ever fires) run the same
work synchronously. A result is only built in Object mode: if the user is in Edit mode when a
fit ends, it waits (Esc discards it).
"""
from __future__ import annotations

import bpy

from ..fz_blender_addon import common, jobs

TIMER_S = 0.1


class JobOperator:
    """Mixin. Subclasses define ``make_job(context)`` or ``make_steps(context)``, and
    ``finish(context, result) -> set``; its ``poll`` greys them out while a job runs."""

    def make_job(self, context):  # pragma: no cover - overridden
        raise NotImplementedError

    make_steps = None  # or a method returning an iterator (see the module docstring)

    def finish(self, context, result):  # pragma: no cover - overridden
        raise NotImplementedError

    # -- entry points -----------------------------------------------------------------------
    @classmethod
    def job_poll(cls, context) -> bool:
        return common.object_mode_poll(context) and not jobs.busy()

    @classmethod
    def poll(cls, context):  # greyed out while a job runs, or outside Object mode
        return cls.job_poll(context)

    def invoke(self, context, event):
        return self._launch(context, modal=not bpy.app.background and context.window is not None)

    def execute(self, context):
        return self._launch(context, modal=False)

    # -- helpers ----------------------------------------------------------------------------
    def _show(self, context, done: int, total: int, text: str, modal: bool) -> None:
        wm = context.window_manager
        frac = (done / total) if total else 0.0
        try:
            wm.progress_update(int(round(1000 * frac)))
        except Exception:
            pass
        msg = f"FZ Fit: {self._title}: {text}" + (f" ({done}/{total})" if total else "") + \
            (" - Esc to cancel" if modal else "")
        self._last_text = msg
        if modal:
            self._status(context, msg)
        elif bpy.app.background and total:
            print(msg, flush=True)

    def _status(self, context, text) -> None:
        ws = getattr(context, "workspace", None)
        if ws is not None:
            try:
                ws.status_text_set(text)
            except Exception:
                pass
        area = getattr(self, "_area", None)
        if area is not None:
            try:
                area.header_text_set(text)
            except (ReferenceError, AttributeError, RuntimeError):
                self._area = None

    def _launch(self, context, modal: bool):
        def start():
            steps = None
            if self.make_steps is not None:
                self._title, steps = self.make_steps(context)
            else:
                self._title, work = self.make_job(context)
            wm = context.window_manager
            if not modal:
                wm.progress_begin(0, 1000)
                try:
                    if steps is not None:
                        claim = jobs.Job(self._title, None)
                        claim.claim()
                        try:
                            result = self._drain_steps(context, steps)
                        finally:
                            claim.release()
                    else:
                        result = jobs.Job(self._title, work).run_sync(
                            on_progress=lambda d, t, txt: self._show(context, d, t, txt, False))
                finally:
                    wm.progress_end()
                return self.finish(context, result)
            self.begin_modal(context, work=None if steps is not None else work, steps=steps)
            self._timer = wm.event_timer_add(TIMER_S, window=context.window)
            wm.modal_handler_add(self)
            return {"RUNNING_MODAL"}

        return common.run_reporting(self, start)

    def begin_modal(self, context, work=None, steps=None) -> None:
        """The modal state: start the worker thread (or claim the job slot for ``steps``),
        begin the progress display. ``modal`` then drives it on every timer event."""
        self._title = getattr(self, "_title", "FZ Fit")
        self._steps, self._job, self._claim, self._timer = steps, None, None, None
        if steps is None:
            self._job = jobs.Job(self._title, work).start()
        else:  # a main-thread job still counts as the one running job
            self._claim = jobs.Job(self._title, None)
            self._claim.claim()
        self._result, self._error, self._done, self._waiting = None, None, False, False
        self._area = getattr(context, "area", None)
        context.window_manager.progress_begin(0, 1000)
        self._show(context, 0, 0, "starting", True)

    def _drain_steps(self, context, steps):
        while True:
            try:
                done, total, text = next(steps)
            except StopIteration as stop:
                return stop.value
            self._show(context, done, total, text, False)

    def _cleanup(self, context) -> None:
        wm = context.window_manager
        timer = getattr(self, "_timer", None)
        if timer is not None:
            try:
                wm.event_timer_remove(timer)
            except Exception:
                pass
            self._timer = None
        try:
            wm.progress_end()
        except Exception:
            pass
        self._status(context, None)
        steps = getattr(self, "_steps", None)
        if steps is not None:
            steps.close()  # runs the generator's clean-up (temporary objects, settings)
            self._steps = None
        claim = getattr(self, "_claim", None)
        if claim is not None:
            claim.release()
            self._claim = None

    # -- modal ------------------------------------------------------------------------------
    def modal(self, context, event):
        if event.type == "ESC" and event.value == "PRESS":
            if self._waiting:
                self._cleanup(context)
                self.report({"WARNING"}, f"{self._title}: result discarded")
                return {"CANCELLED"}
            if self._job is not None:
                self._job.cancel()
                self._status(context, f"FZ Fit: {self._title}: cancelling after the current frame...")
                return {"RUNNING_MODAL"}
            self._cleanup(context)
            self.report({"WARNING"}, f"{self._title}: cancelled")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        if not self._done:
            if self._job is not None:
                self._poll_job(context)
            else:
                self._step(context)
        if not self._done:
            return {"PASS_THROUGH"}
        if self._error is not None:
            self._cleanup(context)
            err = self._error

            def fail():
                raise err
            return common.run_reporting(self, fail)
        if context.mode != "OBJECT":
            if not self._waiting:
                self._waiting = True
                self._status(context, f"FZ Fit: {self._title}: finished - switch to Object mode to add the result "
                                      "(Esc discards it)")
            return {"PASS_THROUGH"}
        self._cleanup(context)
        result = self._result
        return common.run_reporting(self, lambda: self.finish(context, result))

    def _poll_job(self, context) -> None:
        for ev in self._job.poll():
            if ev[0] == "progress":
                self._show(context, ev[1], ev[2], ev[3], True)
            elif ev[0] == "done":
                self._result, self._done = ev[1], True
            elif ev[0] == "error":
                self._error, self._done = ev[1], True

    def _step(self, context) -> None:
        try:
            done, total, text = next(self._steps)
        except StopIteration as stop:
            self._result, self._done = stop.value, True
            self._steps = None
        except Exception as e:  # noqa: BLE001 - reported by run_reporting
            self._error, self._done = e, True
            self._steps = None
        else:
            self._show(context, done, total, text, True)

    def cancel(self, context):
        """Blender ends the modal operator (window closed, file loaded): stop the job."""
        job = getattr(self, "_job", None)
        if job is not None:
            job.cancel()
        self._cleanup(context)
