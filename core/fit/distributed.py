"""Fitting whole datasets as many independent tasks: on Dask's distributed scheduler, or one
after another in this process.

A job fits the selected frames of many recordings with one or more methods. It is cut into
``FitTask``s: one per (method, recording), or per chunk of a long recording (``plan_tasks``).
Frames inside a task stay sequential, so each warm-starts from the one before. A chunk after
the first starts with one *overlap* frame (the last frame of the chunk before): the task fits it
only to warm-start its first frame and never writes it; when that frame is already fitted in
the output folder, its fit is read back instead (exactly the warm start of a sequential run).

Each task writes into a private scratch folder inside the method's output folder and moves every
finished frame into place with ``os.replace`` (mesh, metrics, then the pkl that marks the frame
done), so the output folder never holds a partial or temporary file, whatever happens to the
worker. A task skips frames that are already done (``fz fit --resume``'s semantics, using
``core.data.is_done``); with ``overwrite`` it skips only frames this job has fitted already
(its ledger, ``<method>/.fz-many/<job>/fitted/``). So a task that is run again, by Dask after
its worker died or by the user after any failure, does only what is left.

``run_task`` is what runs on a worker; ``run_job`` runs a task list on a Dask client (or in this
process when the client is None) and reports per-frame progress; ``open_client`` starts or
connects to a cluster. Dask is imported only when a client is used: the sequential path needs
only the engine (this is what Blender uses when no workers are asked for).
"""
from __future__ import annotations

import os
import queue
import shutil
import time
import uuid
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Callable

SCRATCH = ".fz-many"  # inside each method's output folder: per-job scratch folders and ledger
INSTALL_HINT = "pip install dask==2026.8.0 distributed==2026.8.0 (the pins of requirements.txt)"


@dataclass(frozen=True)
class FitTask:
    """One unit of work: ``frames`` of ``recording`` fitted with ``method`` (its config's name,
    also the output sub-folder), in order. ``overlap``: a frame before them fitted only to
    warm-start the first (never written), or None. ``chunk``: the chunk's number in the recording."""

    method: str
    recording: str
    frames: tuple
    overlap: str | None = None
    chunk: int = 0

    @property
    def key(self) -> str:
        return f"{self.method}/{self.recording}#{self.chunk}"


@dataclass(frozen=True)
class FitJob:
    """What every task of a job shares. data: the PROX-layout dataset folder (readable from every
    worker); root: the output root, each method's results in ``root/<method>/`` (the layout of
    ``fz fit --out``), on storage every worker writes to; configs: method -> method config (opaque,
    passed through to the fit); job_id: names the job's scratch folders and ledger."""

    data: str
    root: str
    configs: dict
    body_model: str = "anny"
    model_kwargs: dict = field(default_factory=dict)
    overwrite: bool = False
    warm_start: bool = True
    job_id: str = field(default_factory=lambda: uuid.uuid4().hex[:12])


def method_out(root, method: str) -> Path:
    """The output folder of ``method`` under the job's root: ``root/<method>``."""
    return Path(root) / method


def job_dir(job: FitJob, method: str) -> Path:
    """The job's own folder inside a method's output folder (scratch and ledger)."""
    return method_out(job.root, method) / SCRATCH / job.job_id


def plan_tasks(ds, methods: list[str], recordings: list[str], frames_spec=None, chunk: int = 0) -> list[FitTask]:
    """The tasks of a job: for each method and recording, the frames ``ds.select(rec, frames_spec)``
    in one task, or (``chunk`` > 0) in chunks of at most ``chunk`` frames, each after the first
    with the previous selected frame as its overlap frame."""
    return [t for method in methods for rec in recordings
            for t in chunk_tasks(method, rec, ds.select(rec, frames_spec), chunk)]


def chunk_tasks(method: str, recording: str, names: list[str], chunk: int = 0) -> list[FitTask]:
    """``names`` (in fitting order) as one task, or as tasks of at most ``chunk`` frames, each after
    the first with the frame before it as its overlap frame."""
    names = list(names)
    size = int(chunk) if chunk and chunk > 0 else max(1, len(names))
    return [FitTask(method, recording, tuple(names[start:start + size]),
                    overlap=names[start - 1] if start > 0 else None, chunk=k)
            for k, start in enumerate(range(0, len(names), size))]


def _ledger(job: FitJob, method: str, recording: str, frame: str) -> Path:
    return job_dir(job, method) / "fitted" / recording / frame


def is_finished(job: FitJob, method: str, recording: str, frame: str) -> bool:
    """Whether a task of this job leaves ``frame`` alone: its results are complete and, with
    ``overwrite``, were written by this job."""
    from ..data import is_done

    if not is_done(method_out(job.root, method), recording, frame):
        return False
    return not job.overwrite or _ledger(job, method, recording, frame).is_file()


def _done_status(job: FitJob, task: FitTask, frame: str) -> str:
    """A finished frame's status in this job: 'fitted' (by this job) or 'skipped' (before it)."""
    return "fitted" if _ledger(job, task.method, task.recording, frame).is_file() else "skipped"


def pending_frames(job: FitJob, task: FitTask) -> list[str]:
    """The frames of ``task`` that still have to be fitted."""
    return [n for n in task.frames if not is_finished(job, task.method, task.recording, n)]


# -- per worker process: loaded once ---------------------------------------------------------------
_MODELS: dict = {}
_DATASETS: dict = {}


def cached_model(name: str, kwargs: dict | None = None):
    """The body model ``name`` (``load_body_model``'s keyword arguments ``kwargs``), loaded once per process."""
    key = (name, tuple(sorted((kwargs or {}).items())))
    if key not in _MODELS:
        from ..body import load_body_model

        _MODELS[key] = load_body_model(name, **(kwargs or {}))
    return _MODELS[key]


def _dataset(root: str):
    if root not in _DATASETS:
        from ..data import ProxDataset

        _DATASETS[root] = ProxDataset(root)
    return _DATASETS[root]


def fit_frames(ds, recording: str, names: list[str], cfg, model, out: Path, warm_start: bool):
    """Fit ``names`` in order into ``out``, skipping (and warm-starting from) frames done there:
    the one call into the sequential fitting loop. Yields ``FrameOutcome``s."""
    from .batch import fit_recording

    return fit_recording(ds, recording, names, cfg, model, out=out, resume=True, warm_start=warm_start)


def _link_result(src_root: Path, dst_root: Path, recording: str, frame: str) -> None:
    """Make a finished frame of ``src_root`` visible in ``dst_root`` (hard links; copies where the
    file system has none), so the fitting loop skips it and warm-starts from it."""
    from ..data import fit_paths

    src, dst = fit_paths(src_root, recording, frame), fit_paths(dst_root, recording, frame)
    for key in ("mesh", "metrics", "pkl"):
        dst[key].parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(src[key], dst[key])
        except OSError:
            shutil.copyfile(src[key], dst[key])


def _publish(scratch: Path, out: Path, recording: str, frame: str, status: str) -> None:
    """Move a frame's files from the scratch folder into the output folder, each with one
    ``os.replace``: a fitted frame's mesh, metrics and, last, its pkl (the 'done' marker); a failed
    frame's metrics JSON only, after removing any older result (so ``--resume`` retries it)."""
    from ..data import fit_paths

    src, dst = fit_paths(scratch, recording, frame), fit_paths(out, recording, frame)
    for key in ("pkl", "mesh"):  # the done marker goes first, comes back last
        if dst[key].exists() and (key == "pkl" or status != "fitted"):
            dst[key].unlink()
    for key in (("mesh", "metrics", "pkl") if status == "fitted" else ("metrics",)):
        if src[key].is_file():
            dst[key].parent.mkdir(parents=True, exist_ok=True)
            os.replace(src[key], dst[key])


def run_task(job: FitJob, task: FitTask, report: Callable[[dict], None] | None = None) -> dict:
    """Fit one task (on a worker, or here); returns {'key', 'frames': {frame: status}, 'messages'},
    plus 'error' (the message) when the recording cannot be fitted at all (no scene, unreadable
    calibration: an ``FZError``, which a retry would only repeat).

    status per frame: 'fitted' (by this job, in this attempt or an earlier one), 'failed' (its
    metrics JSON says why) or 'skipped' (done before this job). ``report(event)`` is called
    after each frame with {'key', 'frame', 'status', 'message'}. A bad frame never raises.
    """
    from ..errors import FZError

    try:
        return _run_task(job, task, report)
    except FZError as exc:
        return {"key": task.key, "frames": {}, "messages": [], "error": str(exc)}


def _run_task(job: FitJob, task: FitTask, report) -> dict:
    out = method_out(job.root, task.method)
    statuses, messages = {}, []

    def note(frame, status, message=""):
        statuses[frame] = status
        if message:
            messages.append(f"{task.recording}/{frame}: {message}")
        if report is not None:
            report({"key": task.key, "frame": frame, "status": status, "message": message})

    todo = set(pending_frames(job, task))
    for n in task.frames:
        if n not in todo:
            note(n, _done_status(job, task, n))
    if not todo:
        return {"key": task.key, "frames": statuses, "messages": messages}
    names = ([task.overlap] if task.overlap else []) + list(task.frames)
    first = next(i for i, n in enumerate(names) if n in todo)
    names = names[max(0, first - 1):]  # the last finished frame before the work warm-starts it
    ds = _dataset(job.data)
    model = cached_model(job.body_model, job.model_kwargs)
    scratch = job_dir(job, task.method) / "scratch" / f"{task.recording}-{task.chunk}-{uuid.uuid4().hex[:8]}"
    scratch.mkdir(parents=True)
    try:
        for n in names:
            if n not in todo and is_finished(job, task.method, task.recording, n):
                _link_result(out, scratch, task.recording, n)
        for outcome in fit_frames(ds, task.recording, names, job.configs[task.method], model, scratch, job.warm_start):
            if outcome.name not in todo:  # the overlap frame, or one finished before
                continue
            _publish(scratch, out, task.recording, outcome.name, outcome.status)
            if outcome.status == "fitted":
                ledger = _ledger(job, task.method, task.recording, outcome.name)
                ledger.parent.mkdir(parents=True, exist_ok=True)
                ledger.touch()
            note(outcome.name, outcome.status, outcome.message if outcome.status == "failed" else "")
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return {"key": task.key, "frames": statuses, "messages": messages}


def noop(x=None):
    """A task that does nothing (the scheduler's round trip, for benchmarks)."""
    return x


# -- the job ---------------------------------------------------------------------------------------
class Tally:
    """Per-frame statuses of a job, from progress events (which may arrive twice, from a retried
    task) and from the tasks' results (which win). A frame's 'skipped' never replaces another status."""

    def __init__(self, tasks: list[FitTask]):
        self.total = sum(len(t.frames) for t in tasks)
        self.totals: dict = {}  # method -> selected frames
        for t in tasks:
            self.totals[t.method] = self.totals.get(t.method, 0) + len(t.frames)
        self.status: dict = {}
        self.messages: list = []
        self.task_errors: list = []
        self.t0 = time.monotonic()

    def event(self, key: str, frame: str, status: str) -> None:
        k = (key.split("#")[0], frame)
        if status != "skipped" or k not in self.status:
            self.status[k] = status

    def result(self, res: dict, task: FitTask | None = None) -> None:
        """A task's result; one with an 'error' counts as ``error(task, ...)``."""
        if res.get("error") and task is not None:
            self.error(task, res["error"])
            return
        method_rec = res["key"].split("#")[0]
        for frame, status in res["frames"].items():
            self.status[(method_rec, frame)] = status
        self.messages.extend(res.get("messages", []))

    def error(self, task: FitTask, message: str) -> None:
        self.task_errors.append(f"{task.key}: {message}")
        for frame in task.frames:
            self.status.setdefault((f"{task.method}/{task.recording}", frame), "failed")

    def counts(self, method: str | None = None) -> dict:
        """{'fitted', 'failed', 'skipped', 'remaining', 'fps'} (of one method's frames, or of all)."""
        c: dict = {"fitted": 0, "failed": 0, "skipped": 0}
        for (method_rec, _), s in self.status.items():
            if method is None or method_rec.split("/")[0] == method:
                c[s] = c.get(s, 0) + 1
        total = self.total if method is None else self.totals.get(method, 0)
        c["remaining"] = total - c["fitted"] - c["failed"] - c["skipped"]
        c["fps"] = c["fitted"] / max(time.monotonic() - self.t0, 1e-9)
        return c

    def summary(self) -> str:
        c = self.counts()
        return f"{c['fitted']} fitted, {c['failed']} failed, {c['skipped']} skipped (already done)"


def _dask_report(topic: str, event: dict) -> None:
    """Send a progress event from a worker to the job's client (best effort: results are authoritative)."""
    from distributed import get_worker

    try:
        get_worker().log_event(topic, event)
    except ValueError:  # not running on a worker
        pass


def run_job(job: FitJob, tasks: list[FitTask], client=None, on_progress: Callable[[Tally], None] | None = None,
            retries: int = 3, poll_s: float = 0.5) -> Tally:
    """Run ``tasks`` of ``job``: on the Dask ``client`` (one task each, longest first, retried
    ``retries`` times on an error), or one after another here when ``client`` is None.

    ``on_progress(tally)`` is called whenever something changed. A task that still fails is
    recorded in ``tally.task_errors`` (its unfinished frames count as failed); the others go on.
    """
    tally = Tally(tasks)
    work = []
    for task in tasks:  # tasks with nothing left are not sent anywhere
        if pending_frames(job, task):
            work.append(task)
        else:
            tally.result({"key": task.key, "frames": {n: _done_status(job, task, n) for n in task.frames}})
    tasks = work
    if client is None:
        def report(ev):
            tally.event(ev["key"], ev["frame"], ev["status"])
            if on_progress:
                on_progress(tally)

        for task in tasks:
            try:
                tally.result(run_task(job, task, report), task)
            except OSError as exc:
                tally.error(task, str(exc))
            if on_progress:
                on_progress(tally)
        return tally

    events: queue.Queue = queue.Queue()
    topic = f"fz-fit-many-{job.job_id}"
    client.subscribe_topic(topic, lambda ev: events.put(ev[1]))
    pending = {}
    try:
        for task in tasks:
            fut = client.submit(run_task, job, task, partial(_dask_report, topic), key=f"fz-{job.job_id}-{task.key}",
                                retries=retries, priority=len(task.frames), pure=False)
            pending[fut] = task
        while pending:
            changed = False
            try:
                ev = events.get(timeout=poll_s)
                while True:
                    tally.event(ev["key"], ev["frame"], ev["status"])
                    changed = True
                    ev = events.get_nowait()
            except queue.Empty:
                pass
            for fut in [f for f in pending if f.done()]:
                task = pending.pop(fut)
                changed = True
                if fut.status == "finished":
                    tally.result(fut.result(), task)
                else:
                    err = fut.exception()
                    tally.error(task, f"{type(err).__name__}: {err}")
            if changed and on_progress:
                on_progress(tally)
    finally:
        for fut in pending:
            fut.cancel()
        try:
            client.unsubscribe_topic(topic)
        except Exception:  # noqa: BLE001 - the client may be closing
            pass
    return tally


def clean_job(job: FitJob, methods) -> None:
    """Remove the job's scratch folders and ledger (what dead attempts left included)."""
    for method in methods:
        d = job_dir(job, method)
        shutil.rmtree(d, ignore_errors=True)
        try:
            d.parent.rmdir()  # .fz-many, when no other job uses it
        except OSError:
            pass


def open_client(workers: int | None = None, scheduler: str | None = None, cluster: str | None = None,
                jobs: int = 1, retries: int = 3):
    """(client, close): a Dask client on a new ``LocalCluster`` (``workers`` single-threaded worker
    processes, default one per core), on the scheduler at ``scheduler`` (``tcp://HOST:PORT``), or
    (``cluster='slurm'``) on ``jobs`` SLURM jobs started by dask-jobqueue (its settings: cores,
    memory, queue, from dask's configuration, e.g. ``~/.config/dask/jobqueue.yaml``).

    A new cluster's scheduler re-runs the task of a worker that died up to ``retries`` times
    (``distributed.scheduler.allowed-failures``); an existing scheduler keeps its own setting.
    ``FZError`` with the install command when dask, distributed or dask-jobqueue is missing.
    """
    from ..errors import FZError

    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError as exc:
        raise FZError(f"fitting with Dask needs dask and distributed ({exc}): {INSTALL_HINT}") from None
    if scheduler:
        try:
            client = Client(scheduler, timeout=30)
        except (OSError, TimeoutError) as exc:
            raise FZError(f"cannot connect to the Dask scheduler {scheduler}: {exc}") from None
        return client, client.close
    import logging

    if not logging.getLogger().isEnabledFor(logging.INFO):  # Dask's own messages with ``fz -v`` only
        logging.getLogger("distributed").setLevel(logging.WARNING)
    with dask.config.set({"distributed.scheduler.allowed-failures": int(retries)}):
        if cluster == "slurm":
            try:
                from dask_jobqueue import SLURMCluster
            except ImportError:
                raise FZError("--cluster slurm needs dask-jobqueue: pip install dask-jobqueue==0.9.0, then set "
                              "the jobs' cores, memory and queue in ~/.config/dask/jobqueue.yaml") from None
            try:
                cl = SLURMCluster()
            except ValueError as exc:  # e.g. no cores / memory configured
                raise FZError(f"dask-jobqueue's SLURMCluster: {exc} (set jobqueue.slurm.cores and memory "
                              "in ~/.config/dask/jobqueue.yaml)") from None
            cl.scale(jobs=int(jobs))
        elif cluster not in (None, "local"):
            raise FZError(f"unknown cluster kind '{cluster}' (local or slurm)")
        else:
            cl = LocalCluster(n_workers=int(workers or os.cpu_count() or 1), threads_per_worker=1, processes=True,
                              dashboard_address=None)
    client = Client(cl)

    def close():
        client.close()
        cl.close()

    return client, close
