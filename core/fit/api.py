"""The one fitting API: a request in, frame outcomes and progress events out.

Every front end fits through here: ``fz fit`` (``cli.py``), the Blender operators
(``fz_blender_addon/tasks.py``, in a worker thread), ``batch_fit.py`` (through the operators)
and the external engine (``fz fit`` in a child process)::

    run = open_run(FitRequest(data="DATA", recording="REC", method="fz-tsv", out="OUT/fz-tsv"))
    model = load_body_model("anny")
    for event in fit_run(run, model):
        print(event.done, event.total, event.outcome.name, event.outcome.status)

``open_run`` checks everything that can be checked without fitting (the dataset, the
recording, the frames, the method config, frames already in ``out``) and raises ``FZError``
naming the file or key. ``fit_run`` prepares the scene, records the run in ``out/run.json``
and fits the frames in order (``batch.fit_recording``: warm starts, free zones built ahead,
a bad frame failed and reported, results written as each is ready).
"""
from __future__ import annotations

import datetime
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterator

from .config_schema import MethodConfig

if TYPE_CHECKING:  # types only: importing them costs a fit nothing, but not at import time
    from ..data.prox import ProxDataset
    from .batch import FrameOutcome


@dataclass
class FitRequest:
    """What to fit: one method over frames of one recording of a PROX-layout dataset.

    frames: a selection (``ProxDataset.select``: names, ``#i`` / slices of indices; None: all)
    unless ``names`` lists the frames exactly. out: this method's results folder (PROX layout),
    or None to keep the results in memory. overrides: ``key=value`` config changes.
    """

    data: str
    recording: str
    method: str = "fz-tsv"
    frames: str | None = None
    names: list | None = None
    out: str | None = None
    resume: bool = False
    overwrite: bool = False
    overrides: list = field(default_factory=list)
    warm_start: bool = True


@dataclass
class FitRun:
    """A checked request: the dataset, the config, the frame names, what is already done."""

    request: FitRequest
    dataset: ProxDataset
    config: MethodConfig
    names: list
    done: list                 # frames already fitted in ``out``
    out: Path | None

    @property
    def method(self) -> str:
        return self.config.method


@dataclass
class FitEvent:
    """Progress: ``done`` of ``total`` frames; ``outcome`` the frame just finished (None for
    a message only, e.g. while the scene is prepared)."""

    done: int
    total: int
    message: str
    outcome: FrameOutcome | None = None
    warnings: list = field(default_factory=list)  # the scene's problems, which flag every fit


def open_run(request: FitRequest, dataset=None) -> FitRun:
    """Check ``request`` (``FZError`` naming the file, key or frame); nothing is written."""
    from ..data import ProxDataset
    from ..errors import FZError, ParameterError
    from .batch import already_done
    from .config import load_config

    rec = (request.recording or "").strip()
    if not rec:
        raise ParameterError("no recording given")
    cfg = load_config(request.method, list(request.overrides))
    ds = dataset if dataset is not None else ProxDataset(request.data)
    ds.recording_dir(rec)
    if request.names:
        names = list(request.names)
        unknown = [n for n in names if n not in set(ds.frames(rec))]
        if unknown:
            raise ParameterError(f"recording {rec} has no frame '{unknown[0]}'")
    else:
        names = ds.select(rec, request.frames)
    out = Path(request.out) if request.out else None
    done = already_done(out, rec, names) if out is not None else []
    if out is not None and done and not (request.resume or request.overwrite):
        raise FZError(f"{out / rec}: {len(done)} of the {len(names)} selected frame(s) are already fitted "
                      f"(e.g. {done[0]}); use --resume to skip them or --overwrite to replace them")
    return FitRun(request, ds, cfg, names, done, out)


def fit_run(run: FitRun, model, prep=None, should_stop: Callable[[], bool] | None = None) -> Iterator[FitEvent]:
    """Fit ``run``'s frames with ``model`` (a ``core.body`` model); one event per frame, after
    a first message. prep: a ``ScenePrep`` of the recording's scene (default: prepared here,
    cached per scene). should_stop: polled between frames (ESC in Blender)."""
    from .batch import fit_recording
    from .scene_prep import prepare_scene

    req, ds, total = run.request, run.dataset, len(run.names)
    yield FitEvent(0, total, f"{run.method}: preparing the scene")
    if prep is None:
        scene = ds.load_scene(ds.scene_name(req.recording))
        prep = prepare_scene(scene, calibration=ds.calibration(), sdf_dim=run.config.scene.sdf_dim)
    if prep.warnings:
        yield FitEvent(0, total, f"{run.method}: scene prepared", warnings=list(prep.warnings))
    if run.out is not None:
        run.out.mkdir(parents=True, exist_ok=True)
        write_run_json(run.out, run.config, model, str(ds.root), req.recording, list(req.overrides))
    done = 0
    for outcome in fit_recording(ds, req.recording, run.names, run.config, model, out=run.out,
                                 resume=req.resume and run.out is not None, overwrite=req.overwrite,
                                 warm_start=req.warm_start, prep=prep, should_stop=should_stop):
        done += 1
        yield FitEvent(done, total, f"{run.method}: {outcome.name} {outcome.status}", outcome)


# -- run.json --------------------------------------------------------------------------------
def _versions() -> dict:
    import platform

    import numpy
    import scipy
    import torch

    out = {"python": platform.python_version(), "torch": torch.__version__, "numpy": numpy.__version__,
           "scipy": scipy.__version__}
    try:
        from importlib.metadata import version

        out["fz-fit-engine"] = version("fz-fit-engine")
    except Exception:  # not installed as a package (the Blender extension)
        out["fz-fit-engine"] = "unknown"
    return out


def _machine() -> dict:
    import os
    import platform

    import torch

    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads()}


def write_run_json(out: Path, cfg: MethodConfig, model, data_root: str, recording: str, overrides) -> None:
    """``OUT/run.json``: the method, its whole config, the body model, the data, the recordings
    fitted into OUT so far, versions and machine. ``FZError`` when OUT holds another method."""
    from ..data import atomic_write_json
    from ..errors import FZError

    path = Path(out) / "run.json"
    recordings = []
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError):
            old = {}
        from .config import canonical_method

        if old.get("method") is not None and canonical_method(old["method"]) != cfg.method:
            raise FZError(f"{path}: this folder holds results of method '{old.get('method')}', not "
                          f"'{cfg.method}' (use another output folder)")
        recordings = list(old.get("recordings", []))
    if recording not in recordings:
        recordings.append(recording)
    atomic_write_json(path, {
        "method": cfg.method, "config": cfg.to_dict(),
        "body_model": {"name": model.name, "topology": getattr(model, "topology", None),
                       "num_vertices": int(model.num_vertices)},
        "data": str(Path(data_root).resolve()), "recordings": recordings, "overrides": list(overrides),
        "versions": _versions(), "machine": _machine(),
        "written": datetime.datetime.now().isoformat(timespec="seconds"),
    })
