"""``fz fit-many``: fit whole datasets with one or more methods, spread over many processes or machines.

    fz fit-many --data DIR --method M[,M2...] --out ROOT [--recordings A,B] [--frames SPEC]
                [--workers N | --scheduler tcp://HOST:PORT | --cluster slurm --jobs N]
                [--chunk N] [--resume | --overwrite] [--set key=value ...] [--retries N]

One task per recording and method (or per ``--chunk`` frames of a long recording, each chunk
warm-started by fitting one overlap frame before it, not written), on Dask's distributed
scheduler: by default a ``LocalCluster`` with one single-threaded worker process per core;
``--scheduler`` uses a running cluster (every worker must see DIR and ROOT at the same paths);
``--cluster slurm --jobs N`` starts N SLURM jobs with dask-jobqueue (``pip install
dask-jobqueue``; cores, memory and queue come from ``~/.config/dask/jobqueue.yaml``), e.g.::

    fz fit-many --data /shared/prox --method fz-tsv,prox-d --out /shared/results --cluster slurm --jobs 20 --resume

``--workers 0`` fits everything in this process, one task after another, without Dask.
Results go to ``ROOT/<method>/``, the layout of ``fz fit --out``, so ``fz eval --results ROOT``
reads them. ``--resume`` skips finished frames (a re-run after any failure finishes the job; a
run with nothing left says so and fits nothing); ``--overwrite`` refits them; with neither,
existing results are an error. The task of a worker that died is run again (``--retries``).

Exit status, as ``fz fit``'s: 0 when every selected frame was fitted or skipped; 3 when some
frames failed and the others were fitted or skipped (each failed frame has its metrics JSON with
the reason); 1 on a user error, when a recording could not be fitted at all (no scene, a task
that failed every retry), or when no frame could be fitted.
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

PROG = "fz fit-many"


def register(parser) -> None:
    from .cli import FRAMES_HELP, add_fit_options
    from .config import METHODS

    parser.add_argument("--data", required=True, help="PROX-layout dataset folder")
    parser.add_argument("--method", required=True,
                        help=f"comma-separated methods: {', '.join(METHODS)} or config .toml paths")
    parser.add_argument("--out", required=True, help="output root: one sub-folder per method (ROOT/<method>)")
    parser.add_argument("--recordings", default=None, help="comma-separated recordings (default: all)")
    parser.add_argument("--frames", default=None, help=f"{FRAMES_HELP}, in each recording")
    parser.add_argument("--workers", type=int, default=None,
                        help="worker processes of the local cluster (default: one per core; 0: no Dask, this process)")
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="use this running Dask scheduler")
    parser.add_argument("--cluster", choices=("local", "slurm"), default="local",
                        help="local (default) or slurm (dask-jobqueue)")
    parser.add_argument("--jobs", type=int, default=1, help="SLURM jobs to start with --cluster slurm")
    parser.add_argument("--chunk", type=int, default=0,
                        help="split recordings into tasks of at most N frames (default 0: one task per recording)")
    parser.add_argument("--retries", type=int, default=3, help="times a failed task or a dead worker's task is re-run")
    add_fit_options(parser)


def _write_run_jsons(job, methods, recordings, model, args) -> None:
    """Each method folder's run.json (config, versions, recordings), as ``fz fit`` writes it."""
    from .api import write_run_json

    for method in methods:
        out = Path(job.root) / method
        out.mkdir(parents=True, exist_ok=True)
        for rec in recordings:
            write_run_json(out, job.configs[method], model, args.data, rec, list(args.set))


def prepare(args):
    """(job, tasks, recordings): the configs loaded, the frames selected, existing results checked.
    Raises ``FZError`` on a bad method, recording or frame selection, or on existing results
    without --resume / --overwrite."""
    from ..data import ProxDataset
    from ..errors import FZError, ParameterError
    from .config import load_config
    from .distributed import FitJob, is_finished, plan_tasks

    ds = ProxDataset(args.data)
    configs = {}
    for spec in [m.strip() for m in args.method.split(",") if m.strip()]:
        cfg = load_config(spec, args.set)
        name = cfg.method
        if name in configs:
            raise ParameterError(f"--method: '{name}' given twice")
        configs[name] = cfg
    if not configs:
        raise ParameterError("--method: no method given")
    recordings = [r.strip() for r in args.recordings.split(",") if r.strip()] if args.recordings else ds.recordings()
    for rec in recordings:
        ds.recording_dir(rec)  # a clear error naming a missing recording
    kwargs = {"model_path": args.model_path} if args.model_path else {}
    job = FitJob(data=str(Path(args.data).resolve()), root=str(Path(args.out).resolve()), configs=configs,
                 body_model=args.body_model, model_kwargs=kwargs, overwrite=bool(args.overwrite),
                 warm_start=not args.no_warm_start)
    tasks = plan_tasks(ds, list(configs), recordings, args.frames, args.chunk)
    if not args.overwrite and not args.resume:
        for t in tasks:
            done = [n for n in t.frames if is_finished(job, t.method, t.recording, n)]
            if done:
                raise FZError(f"{Path(job.root) / t.method / t.recording}: {len(done)} of the selected frame(s) are "
                              f"already fitted (e.g. {done[0]}); use --resume to skip them or --overwrite to replace them")
    return job, tasks, recordings


def run(args) -> int:
    from tqdm import tqdm

    from .distributed import cached_model, clean_job, open_client, pending_frames, run_job

    job, tasks, recordings = prepare(args)
    methods = list(job.configs)
    total = sum(len(t.frames) for t in tasks)
    work = [t for t in tasks if pending_frames(job, t)]
    todo = sum(len(pending_frames(job, t)) for t in work)
    if not work:
        print(f"{PROG}: nothing to do: all {total} selected frame(s) of {len(methods)} method(s) are already fitted "
              f"in {job.root} (0 fitted, 0 failed, {total} skipped)", file=sys.stderr)
        return 0
    workers = min(args.workers or os.cpu_count() or 1, len(work))  # no idle local workers loading a model
    where = ("this process" if args.workers == 0 else args.scheduler if args.scheduler
             else f"{args.jobs} SLURM job(s)" if args.cluster == "slurm"
             else f"a local cluster of {workers} worker process(es)")
    print(f"{PROG}: {todo} of {total} frame(s) to fit ({', '.join(methods)}; {len(recordings)} recording(s)) "
          f"in {len(work)} task(s) on {where}", file=sys.stderr)
    client, close = (None, None) if args.workers == 0 else \
        open_client(workers, args.scheduler, None if args.cluster == "local" else args.cluster, args.jobs, args.retries)
    try:
        model = cached_model(job.body_model, job.model_kwargs)  # for run.json; a bad model fails here
        _write_run_jsons(job, methods, recordings, model, args)
    except BaseException:
        if close is not None:
            close()
        raise
    bar = tqdm(total=total, desc=PROG, unit="frame", disable=args.no_progress)

    def progress(tally):
        c = tally.counts()
        bar.n = c["fitted"] + c["failed"] + c["skipped"]
        bar.set_postfix(fitted=c["fitted"], failed=c["failed"], left=c["remaining"], fit_per_s=f"{c['fps']:.2f}",
                        refresh=False)
        bar.refresh()

    try:
        tally = run_job(job, tasks, client, on_progress=progress, retries=args.retries)
    finally:
        bar.close()
        if close is not None:
            close()
        clean_job(job, methods)
    for line in tally.messages:
        print(f"{PROG}: {line}", file=sys.stderr)
    for line in tally.task_errors:
        print(f"{PROG}: error: task {line}", file=sys.stderr)
    if len(methods) > 1:
        for m in methods:
            cm = tally.counts(m)
            print(f"{PROG}: {m}: {cm['fitted']} fitted, {cm['failed']} failed, {cm['skipped']} skipped", file=sys.stderr)
    c = tally.counts()
    seconds = time.monotonic() - tally.t0
    print(f"{PROG}: {c['fitted']} fitted, {c['failed']} failed, {c['skipped']} skipped (already done) "
          f"in {seconds:.0f} s ({c['fitted'] / max(seconds, 1e-9):.2f} frames/s); results in {job.root}", file=sys.stderr)
    if tally.task_errors:
        return 1
    if not c["failed"]:
        return 0
    return 3 if c["fitted"] or c["skipped"] else 1
