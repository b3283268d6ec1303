"""``fz fit-many`` (core.fit.distributed): the same results as ``fz fit``, each frame written once,
a dead worker's task run again, a re-run with nothing left fits nothing.

Data: the tiny hand-made PROX folder of ``prox_fixtures`` (random keypoints, so the fits mean
nothing; bad frames included), fitted with smplify-d cut down to a few iterations.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from core.cli import main
from core.data import fit_paths, is_done
from tests import prox_fixtures as F

ROOT = Path(__file__).resolve().parent.parent
FAST = ["--set", "optim.max_iter=2", "--set", "optim.max_outer=1", "--set", "init.max_iter=3",
        "--set", "init.yaw_sweep_deg=90.0", "--set", "init.always_flip=false", "--set", "scene.sdf_dim=16"]
RECS = [F.REC_GOOD, F.REC_BAD]
FRAMES = "0:3"  # REC_GOOD: 3 good frames; REC_BAD: one good, one without depth, one with a bad colour image


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return F.build_dataset(tmp_path_factory.mktemp("prox"))


def _many(dataset, root, *extra):
    return main(["fit-many", "--data", str(dataset), "--method", "smplify-d", "--out", str(root),
                 "--recordings", ",".join(RECS), "--frames", FRAMES, *FAST, "--no-progress", *extra])


def _selected(dataset):
    from core.data import ProxDataset

    ds = ProxDataset(dataset)
    return {rec: ds.select(rec, FRAMES) for rec in RECS}


def _same_fit(a: Path, b: Path) -> bool:
    """The two pkls hold the same keys and bitwise equal values."""
    import numpy as np

    from core.data import read_fit

    fa, fb = read_fit(a), read_fit(b)
    flat = lambda f: {**{k: v for k, v in f.items() if k != "model_params"},  # noqa: E731
                      **{f"model_params.{k}": v for k, v in f["model_params"].items()}}
    fa, fb = flat(fa), flat(fb)
    return fa.keys() == fb.keys() and all(
        np.array_equal(np.asarray(fa[k]), np.asarray(fb[k])) and np.asarray(fa[k]).dtype == np.asarray(fb[k]).dtype
        for k in fa)


def _files(root: Path) -> list[Path]:
    return sorted(p for p in Path(root).rglob("*") if p.is_file())


def _assert_clean(root: Path) -> None:
    """No temporary, partial or scratch file anywhere under the results root."""
    leftovers = [p for p in Path(root).rglob("*") if p.name.endswith((".tmp", ".part")) or ".fz-many" in p.parts]
    assert not leftovers, leftovers


def _untimed(value):
    """A metrics JSON without its wall-clock times (the only thing that differs between two runs)."""
    if isinstance(value, dict):
        return {k: _untimed(v) for k, v in value.items() if k not in ("timings", "seconds")}
    if isinstance(value, list):
        return [_untimed(v) for v in value]
    return value


def _metrics(path: Path) -> dict:
    return _untimed(json.loads(path.read_text()))


@pytest.fixture(scope="module")
def reference(dataset, tmp_path_factory):
    """``fz fit`` of each recording, one after another in this process."""
    out = tmp_path_factory.mktemp("ref") / "smplify-d"
    for rec in RECS:
        assert main(["fit", "--data", str(dataset), "--recording", rec, "--frames", FRAMES, "--method", "smplify-d",
                     "--out", str(out), *FAST, "--no-progress"]) in (0, 3)  # 3: REC_BAD's frame without depth
    return out


@pytest.fixture(scope="module")
def two_workers(dataset, tmp_path_factory):
    """``fz fit-many`` with a 2-worker LocalCluster; its stderr and the files' modification times."""
    import io
    from contextlib import redirect_stderr

    root = tmp_path_factory.mktemp("many")
    err = io.StringIO()
    with redirect_stderr(err):
        rc = _many(dataset, root, "--workers", "2", "--resume")
    return {"root": root, "rc": rc, "stderr": err.getvalue(),
            "mtimes": {p: p.stat().st_mtime_ns for p in _files(root)}}


@pytest.mark.slow
def test_two_workers_fit_every_frame_once_as_fz_fit_does(dataset, reference, two_workers):
    root, r = two_workers["root"], two_workers
    assert r["rc"] == 3, r["stderr"]  # as fz fit: some frames failed, the others were fitted
    out = root / "smplify-d"
    n = 0
    for rec, names in _selected(dataset).items():
        for name in names:
            mine, ref = fit_paths(out, rec, name), fit_paths(reference, rec, name)
            assert _metrics(mine["metrics"]) == _metrics(ref["metrics"]), (rec, name)
            assert is_done(out, rec, name) == is_done(reference, rec, name), (rec, name)
            if is_done(reference, rec, name):
                assert mine["mesh"].read_bytes() == ref["mesh"].read_bytes(), (rec, name)  # bitwise
                assert _same_fit(mine["pkl"], ref["pkl"]), (rec, name)
                n += 1
    assert n == 5  # all but REC_BAD's frame without depth, which has a failed metrics JSON in both
    # exactly the files fz fit writes (once each: one file per frame and kind), and nothing else
    rel = lambda base: sorted(str(p.relative_to(base)) for p in _files(base) if p.name != "run.json")  # noqa: E731
    assert rel(out) == rel(reference)
    _assert_clean(root)
    run = json.loads((out / "run.json").read_text())
    assert run["method"] == "smplify-d" and sorted(run["recordings"]) == sorted(RECS)
    assert "5 fitted, 1 failed, 0 skipped" in r["stderr"]
    # without --resume / --overwrite existing results are an error, as with fz fit
    assert _many(dataset, root, "--workers", "0") == 1


@pytest.mark.slow
def test_sequential_chunks_warm_start_from_the_written_overlap_frame(dataset, reference, tmp_path, capsys):
    """In this process (no Dask), chunks of one frame run in order: each chunk's overlap frame is
    already fitted, so it is read back for the warm start and the fits equal fz fit's bitwise."""
    root = tmp_path / "seq"
    assert main(["fit-many", "--data", str(dataset), "--method", "smplify-d", "--out", str(root), "--recordings",
                 F.REC_GOOD, "--frames", FRAMES, "--chunk", "1", "--workers", "0", *FAST, "--no-progress"]) == 0
    assert "3 fitted, 0 failed, 0 skipped" in capsys.readouterr().err
    for name in _selected(dataset)[F.REC_GOOD]:
        mine, ref = fit_paths(root / "smplify-d", F.REC_GOOD, name), fit_paths(reference, F.REC_GOOD, name)
        assert _same_fit(mine["pkl"], ref["pkl"]), name
        assert mine["mesh"].read_bytes() == ref["mesh"].read_bytes(), name
    _assert_clean(root)


@pytest.mark.slow
def test_an_overlap_frame_is_fitted_but_not_written(dataset, tmp_path):
    from core.data import ProxDataset
    from core.fit.config import load_config
    from core.fit.distributed import FitJob, plan_tasks, run_task

    ds = ProxDataset(dataset)
    sets = [FAST[i + 1] for i in range(0, len(FAST), 2)]
    job = FitJob(data=str(dataset), root=str(tmp_path), configs={"smplify-d": load_config("smplify-d", sets)})
    tasks = plan_tasks(ds, ["smplify-d"], [F.REC_GOOD], FRAMES, chunk=2)
    names = ds.select(F.REC_GOOD, FRAMES)
    assert [(t.frames, t.overlap) for t in tasks] == [(tuple(names[:2]), None), (tuple(names[2:]), names[1])]
    events = []
    res = run_task(job, tasks[1], events.append)  # the second chunk first: its overlap frame is not done
    assert res["frames"] == {names[2]: "fitted"} and [e["frame"] for e in events] == [names[2]]
    out = tmp_path / "smplify-d"
    assert is_done(out, F.REC_GOOD, names[2])
    assert not any(p.exists() for p in fit_paths(out, F.REC_GOOD, names[1]).values())  # fitted, not written
    assert not any(p.exists() for p in fit_paths(out, F.REC_GOOD, names[0]).values())
    assert run_task(job, tasks[1])["frames"] == {names[2]: "fitted"}  # again: this job's own, not refitted
    assert is_done(out, F.REC_GOOD, names[2])


def _workers(pid: int) -> list:
    import psutil

    return [p for p in psutil.Process(pid).children(recursive=True)
            if any("spawn_main" in a for a in p.cmdline())]


def _kill_cmd(dataset, root):
    return ["fit-many", "--data", str(dataset), "--method", "smplify-d", "--out", str(root), "--recordings",
            F.REC_GOOD, "--frames", "0:4", "--chunk", "2", "--workers", "2", "--resume", *FAST, "--no-progress"]


@pytest.fixture(scope="module")
def killed_run(dataset, tmp_path_factory):
    """The job in a child process; one of its two workers is killed once the first frame is written."""
    root = tmp_path_factory.mktemp("killed")
    proc = subprocess.Popen([sys.executable, "-m", "core.cli", *_kill_cmd(dataset, root)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed, written = None, None
    try:
        deadline = time.monotonic() + 600
        results = root / "smplify-d" / F.REC_GOOD / "results"
        while proc.poll() is None and time.monotonic() < deadline:
            done = list(results.glob("*/000.pkl")) if results.is_dir() else []
            workers = _workers(proc.pid) if done else []
            if workers:  # a frame is written: kill a worker in the middle of its task
                written = len(done)
                killed = workers[0].pid
                os.kill(killed, signal.SIGKILL)
                break
            time.sleep(0.2)
        _, stderr = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    return {"root": root, "rc": proc.returncode, "stderr": stderr, "killed": killed, "written": written,
            "mtimes": {p: p.stat().st_mtime_ns for p in _files(root)}}


@pytest.mark.slow
def test_a_killed_worker_s_task_is_run_again(killed_run):
    r, root = killed_run, killed_run["root"]
    assert r["killed"] is not None and r["written"] < 4, "the job ended before a worker could be killed"
    assert r["rc"] == 0, r["stderr"][-3000:]
    names = [F.frame_name(i) for i in (1, 2, 3, 4)]
    assert all(is_done(root / "smplify-d", F.REC_GOOD, n) for n in names)
    assert "4 fitted, 0 failed, 0 skipped" in r["stderr"], r["stderr"][-3000:]
    files = [str(p.relative_to(root)) for p in _files(root) if p.name != "run.json"]
    assert len(files) == 12 and len(set(files)) == 12  # three per frame, once each
    _assert_clean(root)


@pytest.mark.slow
def test_the_same_command_twice_fits_nothing_the_second_time(dataset, killed_run, capsys):
    root = killed_run["root"]
    assert main(_kill_cmd(dataset, root)) == 0
    err = capsys.readouterr().err
    assert "nothing to do" in err and "0 fitted, 0 failed, 4 skipped" in err, err
    assert {p: p.stat().st_mtime_ns for p in _files(root)} == killed_run["mtimes"]  # nothing written
    _assert_clean(root)


def test_missing_engines_name_the_install_command(monkeypatch):
    from core.errors import FZError
    from core.fit import distributed as D

    monkeypatch.setitem(sys.modules, "dask_jobqueue", None)
    with pytest.raises(FZError, match="pip install dask-jobqueue"):
        D.open_client(cluster="slurm", jobs=2)
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(FZError, match="pip install dask==.* distributed=="):
        D.open_client(workers=1)


def test_tally_keeps_a_retried_task_s_work():
    from core.fit.distributed import FitTask, Tally

    t = FitTask("fz-tsv", "rec", ("a", "b", "c"))
    tally = Tally([t])
    tally.event(t.key, "a", "fitted")
    tally.event(t.key, "a", "skipped")  # the retried task sees its own earlier work as done
    assert tally.counts()["fitted"] == 1 and tally.counts()["remaining"] == 2
    tally.result({"key": t.key, "frames": {"a": "fitted", "b": "failed", "c": "skipped"}})
    c = tally.counts()
    assert (c["fitted"], c["failed"], c["skipped"], c["remaining"]) == (1, 1, 1, 0)
    t2 = FitTask("fz-tsv", "rec2", ("x",))
    tally2 = Tally([t2])
    tally2.error(t2, "KilledWorker")
    assert tally2.counts()["failed"] == 1 and tally2.task_errors


# -- batch_fit.py (headless Blender) on the same engine ------------------------------------------------
needs_bpy = pytest.mark.skipif(__import__("importlib").util.find_spec("bpy") is None, reason="needs the bpy module")


def _batch(dataset, out, *extra, env=None, timeout=600):
    """``python batch_fit.py -- ...`` in a child process: (returncode, stderr)."""
    env = {**os.environ, **(env or {})}
    env.pop("BLENDER_USER_RESOURCES", None)
    proc = subprocess.run([sys.executable, str(ROOT / "batch_fit.py"), "--", "--data", str(dataset), "--recording",
                           F.REC_GOOD, "--method", "smplify-d", "--out", str(out), *FAST, *extra],
                          cwd=str(out.parent), capture_output=True, text=True, timeout=timeout, env=env)
    return proc.returncode, proc.stderr


@pytest.mark.slow
@pytest.mark.blender
@needs_bpy
def test_batch_fit_with_workers_fits_on_the_engine_and_builds_the_body(dataset, tmp_path):
    out = tmp_path / "smplify-d"
    rc, err = _batch(dataset, out, "--frames", "0:4", "--workers", "2")
    assert rc == 0, err[-3000:]
    assert "4 fitted, 0 skipped (already done), 0 failed" in err, err[-3000:]
    assert all(is_done(out, F.REC_GOOD, F.frame_name(i)) for i in (1, 2, 3, 4))
    assert (out / "blender" / f"{F.REC_GOOD}.blend").stat().st_size > 10_000
    assert json.loads((out / "run.json").read_text())["method"] == "smplify-d"
    _assert_clean(tmp_path)


@pytest.mark.slow
@pytest.mark.blender
@needs_bpy
def test_batch_fit_needs_dask_only_when_asked_for_workers(dataset, tmp_path):
    """With dask and distributed made unimportable, batch_fit.py still fits here, one frame after
    another, and ``--workers`` says how to install them."""
    fake = tmp_path / "no_dask"
    for name in ("dask", "distributed"):
        (fake / name).mkdir(parents=True)
        (fake / name / "__init__.py").write_text(f"raise ImportError('{name} hidden by the test')\n")
    env = {"PYTHONPATH": os.pathsep.join([str(fake), *filter(None, [os.environ.get("PYTHONPATH")])])}
    out = tmp_path / "smplify-d"
    rc, err = _batch(dataset, out, "--frames", "0", "--workers", "2", env=env)
    assert rc == 1 and "pip install dask==" in err and "batch_fit.py: error:" in err, err[-3000:]
    rc, err = _batch(dataset, out, "--frames", "0", env=env)
    assert rc == 0 and "1 fitted" in err, err[-3000:]


def test_a_recording_that_cannot_be_fitted_is_reported_not_retried(dataset, tmp_path):
    import shutil

    from core.data import ProxDataset
    from core.fit.config import load_config
    from core.fit.distributed import FitJob, plan_tasks, run_job

    data = tmp_path / "data"
    shutil.copytree(dataset, data)
    for scan in (data / "scenes").glob("*.ply"):
        scan.unlink()
    job = FitJob(data=str(data), root=str(tmp_path / "out"), configs={"smplify-d": load_config("smplify-d")})
    tasks = plan_tasks(ProxDataset(data), ["smplify-d"], [F.REC_GOOD], "0:2")
    tally = run_job(job, tasks)
    assert len(tally.task_errors) == 1 and "scenes" in tally.task_errors[0], tally.task_errors
    c = tally.counts()
    assert (c["fitted"], c["failed"], c["remaining"]) == (0, 2, 0)
    assert not list((tmp_path / "out").rglob("*.pkl"))
