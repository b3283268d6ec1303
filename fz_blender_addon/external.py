"""The optional external engine: the fit runs in another Python interpreter, as a child process.

Set in the preferences (``external_python``): the path of a Python 3.11+ interpreter that has
the engine's dependencies, for example one with a CUDA build of torch. Fit Body, Fit Sequence
and Compare Methods then run ``<python> -m core.cli fit ...`` (the ``fz fit`` command) with the
extension's folder as the child's working folder and ``PYTHONPATH`` (the child's environment
only: Blender's own ``sys.path`` is never changed), into a results folder in PROX's layout, and
read the results back (``core.data.read_fit``) the way a resumed in-process fit does.

No bpy here: this runs in the job's worker thread. Errors are the engine's ``FZError``s, with a
message naming the interpreter and what is wrong with it.
"""
from __future__ import annotations

import json
import os
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

CHECK_TIMEOUT_S = 180.0  # a cold torch import on a slow disk can take a while
POLL_S = 0.5
STOP_GRACE_S = 10.0
# Imports the engine needs besides torch (module names, as ``import`` spells them).
ENGINE_MODULES = ("numpy", "scipy", "trimesh", "cv2", "anny", "igl", "PIL", "yaml")
# Run by the interpreter under test: prints one JSON line, never raises.
CHECK_SCRIPT = r"""
import importlib, json, sys
out = {"executable": sys.executable, "version": list(sys.version_info[:3]), "missing": {}}
try:
    import torch
    out["torch"] = torch.__version__
    out["torch_file"] = torch.__file__
    out["cuda"] = bool(torch.cuda.is_available())
except Exception as e:
    out["torch_error"] = f"{type(e).__name__}: {e}"
for name in MODULES:
    try:
        importlib.import_module(name)
    except Exception as e:
        out["missing"][name] = f"{type(e).__name__}: {e}"
print("FZ_CHECK " + json.dumps(out))
"""
_checked: dict = {}  # (path, mtime) -> check result


def extension_root() -> Path:
    """The extension's folder (it holds ``core/``): the child's working folder."""
    return Path(__file__).resolve().parent.parent


def _errors():
    from ..core.errors import InputFileError, ParameterError

    return InputFileError, ParameterError


def child_env(cache_dir=None) -> dict:
    """The child's environment: Blender's, with the extension folder first on ``PYTHONPATH``
    and the engine's cache folder shared (so Anny's cache is built once for both)."""
    env = dict(os.environ)
    root = str(extension_root())
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    if cache_dir is not None:
        env["FZ_CACHE_DIR"] = str(cache_dir)
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def check_python(path, timeout: float = CHECK_TIMEOUT_S) -> dict:
    """Validate the external engine ``path``: it exists, is an executable file, runs as Python
    3.11 or later, imports torch and the engine's other dependencies. Returns what it found
    (``{"executable", "version", "torch", "cuda", ...}``; cached while the file is unchanged);
    raises ``InputFileError`` / ``ParameterError`` saying what is wrong."""
    InputFileError, ParameterError = _errors()
    hint = "set another one in Preferences > Add-ons > FZ Fit, or clear it to use the engine bundled with the extension"
    text = str(path or "").strip()
    if not text:
        raise ParameterError("external engine: no Python interpreter set")
    p = Path(text).expanduser()
    if not p.exists():
        raise InputFileError(p, f"external engine: file not found ({hint})")
    if p.is_dir():
        raise InputFileError(p, f"external engine: a folder, not a Python interpreter ({hint})")
    if not os.access(p, os.X_OK):
        raise InputFileError(p, f"external engine: not executable ({hint})")
    key = (str(p), p.stat().st_mtime)
    if key in _checked:
        return _checked[key]
    script = CHECK_SCRIPT.replace("MODULES", repr(ENGINE_MODULES))
    try:
        proc = subprocess.run([str(p), "-c", script], capture_output=True, text=True, timeout=timeout,
                              cwd=str(extension_root()), env=child_env())
    except subprocess.TimeoutExpired:
        raise InputFileError(p, f"external engine: no answer within {timeout:.0f} s") from None
    except OSError as e:
        raise InputFileError(p, f"external engine: cannot run it ({e.strerror or e})") from None
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("FZ_CHECK ")), None)
    if proc.returncode != 0 or line is None:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
        raise InputFileError(p, f"external engine: does not run as Python (exit {proc.returncode}: {tail[0]})")
    info = json.loads(line[len("FZ_CHECK "):])
    if tuple(info["version"][:2]) < (3, 11):
        raise InputFileError(p, "external engine: Python {}.{} is too old, the engine needs 3.11 or later".format(
            *info["version"][:2]))
    if "torch" not in info:
        raise InputFileError(p, f"external engine: cannot import torch ({info.get('torch_error')}); "
                                "install the engine's dependencies into it (pip install -r requirements.txt)")
    if info["missing"]:
        names = ", ".join(f"{k} ({v})" for k, v in info["missing"].items())
        raise InputFileError(p, f"external engine: lacks the engine's dependencies: {names}; "
                                "install them into it (pip install -r requirements.txt)")
    _checked[key] = info
    return info


@dataclass
class ExternalRun:
    """One ``fz fit`` in the external engine: what to run and where the results go."""

    python: str
    data_root: str
    recording: str
    names: list
    method: str
    out: Path
    overrides: list = field(default_factory=list)
    body_model: str = "anny"
    model_path: str | None = None
    resume: bool = False
    warm_start: bool = True


@dataclass
class ExternalOutcome:
    """What the external engine did with one frame (``status``: 'fitted' or 'failed')."""

    name: str
    status: str
    message: str = ""
    flags: list = field(default_factory=list)
    warm: bool = False


def fit_command(run: ExternalRun) -> list[str]:
    """The child's command line: ``<python> -m core.cli fit ...`` (see ``core/fit/cli.py``).
    The frames go as names separated by commas: the child's ``--frames`` reads a value that
    names a frame as that name (never as an index), so ``00001`` stays frame 00001."""
    from ..core.errors import ParameterError

    odd = [n for n in run.names if "," in n or n != n.strip()]
    if odd:
        raise ParameterError(f"frame name {odd[0]!r} cannot be passed to the external engine (a comma or "
                             "surrounding spaces in it)")
    cmd = [run.python, "-m", "core.cli", "fit", "--data", str(run.data_root), "--recording", run.recording,
           "--frames", ",".join(run.names), "--method", run.method, "--out", str(run.out),
           "--resume" if run.resume else "--overwrite", "--no-progress", "--body-model", run.body_model]
    if run.model_path:
        cmd += ["--model-path", str(run.model_path)]
    if not run.warm_start:
        cmd.append("--no-warm-start")
    for text in run.overrides:
        cmd += ["--set", text]
    return cmd


def _frame_record(out: Path, recording: str, name: str) -> dict | None:
    try:
        return json.loads((Path(out) / recording / "metrics" / f"{name}.json").read_text())
    except (OSError, ValueError):
        return None


def finished_frames(out: Path, recording: str, names: list, since: float | None = None) -> list:
    """The frames of ``names`` whose metrics JSON the child has written (fitted or failed);
    with ``since`` (a time stamp), only those written since then (not an earlier run's)."""
    found = []
    for n in names:
        path = Path(out) / recording / "metrics" / f"{n}.json"
        try:
            mtime = path.stat().st_mtime
        except OSError:
            continue
        if since is None or mtime >= since:
            found.append(n)
    return found


def _stop(proc) -> None:
    proc.terminate()
    try:
        proc.wait(STOP_GRACE_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _tail(log) -> list[str]:
    log.seek(0)
    return [ln.rstrip() for ln in log.read().decode(errors="replace").splitlines() if ln.strip()]


def _failure_message(run: ExternalRun, rc, lines: list[str]) -> str:
    errors = [ln for ln in lines if "error:" in ln]
    detail = (errors or lines or ["no output"])[-1]
    return f"external engine {run.python}: fz fit exited {rc}: {detail}"


def run_fit(run: ExternalRun, cache_dir=None, progress=None, should_stop=None) -> list[ExternalOutcome]:
    """Run ``fit_command(run)`` and return one outcome per frame the child finished, in the
    order of ``run.names``. ``progress(n_finished, text)`` while it runs; ``should_stop()``
    True stops the child (frames finished before are kept). ``FitError`` when the child fails
    before finishing any frame (its error line in the message)."""
    from ..core.errors import FitError

    Path(run.out).mkdir(parents=True, exist_ok=True)
    since = None if run.resume else time.time() - 1.0  # --overwrite: an earlier run's files do not count
    with tempfile.TemporaryFile() as log:
        try:
            proc = subprocess.Popen(fit_command(run), cwd=str(extension_root()), env=child_env(cache_dir),
                                    stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        except OSError as e:
            raise FitError(f"external engine {run.python}: cannot start it ({e.strerror or e})") from None
        seen, stopped = -1, False
        while proc.poll() is None:
            if should_stop is not None and should_stop():
                _stop(proc)
                stopped = True
                break
            n = len(finished_frames(run.out, run.recording, run.names, since))
            if progress is not None and n != seen:
                progress(n, f"{run.method}: external engine, {n}/{len(run.names)} frame(s)")
                seen = n
            time.sleep(POLL_S)
        rc = proc.returncode
        lines = _tail(log)
    done = finished_frames(run.out, run.recording, run.names, since)
    if rc != 0 and not stopped and not done:
        raise FitError(_failure_message(run, rc, lines))
    outcomes = []
    for name in done:
        rec = _frame_record(run.out, run.recording, name) or {}
        if rec.get("status") == "failed":
            outcomes.append(ExternalOutcome(name, "failed", str(rec.get("reason") or "fit failed"),
                                            list(rec.get("flags") or [])))
        else:
            outcomes.append(ExternalOutcome(name, "fitted", "", list(rec.get("flags") or []),
                                            bool(rec.get("warm_started"))))
    return outcomes
