"""The engine work behind the operators, as plain functions of plain requests: no bpy here.

Each ``*_work(request)`` returns a ``work(progress, should_stop)`` callable for a ``jobs.Job``:
it may run in a worker thread, so the request carries everything it needs (paths already
resolved, preferences already read) and the result holds only numpy arrays and Python values;
the operators turn it into Blender data on the main thread (``rig_builder``, ``convert``).
Everything here calls the engine (``core``); nothing here computes fitting maths itself.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# The preferences' quality presets, as config overrides applied before the user's own.
QUALITY_OVERRIDES = {
    "fast": ("optim.max_outer=1", "optim.max_iter=5", "warm_start.max_outer=1", "init.yaw_sweep_deg=90.0"),
    "balanced": (),
    "best": ("optim.max_outer=5", "optim.max_iter=20", "warm_start.max_outer=3"),
}
METRIC_KEYS = ("nc", "vnc", "pm", "pm_sq")  # stored per frame on the body (plus time_s)


# -- configs -----------------------------------------------------------------------------------
def parse_overrides(text) -> list[str]:
    """``"optim.max_outer=1; init.max_iter=3"`` (``;`` or new lines between) -> a list of
    ``key=value`` strings (a list or tuple is returned as a list)."""
    if text is None:
        return []
    if isinstance(text, (list, tuple)):
        return [str(t).strip() for t in text if str(t).strip()]
    return [p.strip() for p in str(text).replace("\n", ";").split(";") if p.strip()]


def method_config(method: str, quality: str = "balanced", overrides=()):
    """``load_config(method)`` with the quality preset, then ``overrides``, applied; a bad key
    is a ``ParameterError`` naming it. Every method has every table (the defaults of
    ``core/fit/config_schema.py``), so one list of overrides serves every method."""
    from ..core.fit.config import load_config

    return load_config(method, [*QUALITY_OVERRIDES.get(quality, ()), *parse_overrides(overrides)])


TICK_S = 2.0  # how often the status bar is refreshed while Anny's cache is being built


class _Ticker:
    """Passes the body model's messages on to ``report(text)``; after "building Anny's model
    cache" (about a minute, once per cache folder) it repeats that message every ``TICK_S``
    seconds with the time spent so far, from a timer thread, until ``stop``."""

    def __init__(self, report):
        self._report = report
        self._stop = threading.Event()
        self._thread = None

    def message(self, text: str) -> None:
        self._report(text)
        if text.startswith("building") and self._thread is None:
            t0 = time.monotonic()

            def tick():
                while not self._stop.wait(TICK_S):
                    self._report(f"{text}: {time.monotonic() - t0:.0f} s so far")
            self._thread = threading.Thread(target=tick, name="FZ Fit: cache progress", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(TICK_S + 1.0)


SEED_DIR = "anny_seed"  # Anny's model data shipped in the zips (tools/build_dist.py), v<N>/<file>


def seed_anny_cache(report=None) -> list[Path]:
    """Copy the Anny model data the extension ships (``anny_seed/``, in the zips only) into
    Anny's cache folder (the extension's user folder), for the files not there yet; returns
    the files copied. With them the first run loads in seconds and needs no warp; without
    them (a source install) Anny builds its cache on first use (about a minute)."""
    import shutil

    from ..core.body.anny_model import anny_cache_dir

    seed = Path(__file__).resolve().parent.parent / SEED_DIR
    if not seed.is_dir():
        return []
    cache = anny_cache_dir()
    copied = []
    for src in sorted(p for p in seed.rglob("*") if p.is_file()):
        dst = cache / src.relative_to(seed)
        if dst.is_file() and dst.stat().st_size == src.stat().st_size:
            continue
        if report is not None and not copied:
            report(f"first run: installing Anny's model data into {cache}")
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = dst.with_name(dst.name + ".part")
        shutil.copyfile(src, tmp)
        tmp.replace(dst)  # atomic: a half-copied file is never taken for the cache
        copied.append(dst)
    return copied


def load_model(name: str = "anny", kwargs: dict | None = None, report=None):
    """The body model (built once per process). Anny's shipped model data is installed into
    its cache first (``seed_anny_cache``). ``report(text)``, when given, is told about a
    first-run cache build (Anny without shipped data: about a minute, in the extension's user
    folder) while it lasts."""
    from ..core.body import load_body_model

    if name == "anny":
        seed_anny_cache(report)
    if report is None:
        return load_body_model(name, **dict(kwargs or {}))
    ticker = _Ticker(report)
    try:
        return load_body_model(name, progress=ticker.message, **dict(kwargs or {}))
    finally:
        ticker.stop()


def _dataset(root: str):
    from ..core.data.prox import ProxDataset
    from ..core.errors import ParameterError

    if not root or not str(root).strip():
        raise ParameterError("set the data root (a folder in PROX's layout) in the FZ Fit panel")
    return ProxDataset(root)


# -- fitting -----------------------------------------------------------------------------------
@dataclass
class FitRequest:
    """What to fit. frames: a selection spec (``0``, ``start:stop:step``, names) unless
    ``names`` lists the frames. out_root: results root, fits written to ``<out_root>/<method>``;
    out_dirs: method -> exact output folder (wins over out_root); neither: in memory only."""

    data_root: str
    recording: str
    frames: str | None = None
    names: list | None = None
    methods: tuple = ("fz-tsv",)
    overrides: tuple = ()
    quality: str = "balanced"
    body_model: str = "anny"
    body_model_kwargs: dict = field(default_factory=dict)
    out_root: str | None = None
    out_dirs: dict | None = None
    resume: bool = False
    overwrite: bool = False
    warm_start: bool = True
    external_python: str = ""   # the preferences' external engine (a Python path); empty: in-process


@dataclass
class FrameFit:
    """One fitted frame. params: name -> (1, n) float32, the model's parameters (world frame).
    index: position in the recording's sorted frame list (Blender frame = index + 1).
    status: 'fitted' or 'skipped' (already fitted, read back from the results folder)."""

    name: str
    index: int
    params: dict
    metrics: dict
    seconds: float
    flags: list
    warm: bool = False
    status: str = "fitted"


@dataclass
class MethodFits:
    method: str
    config: object                                # core.fit.config_schema.MethodConfig
    fits: list = field(default_factory=list)      # FrameFit, in the order fitted
    failed: list = field(default_factory=list)    # (frame name, message)
    rig: object = None                            # core.body.rig.BodyRig over ``fits``
    out: str | None = None


@dataclass
class FitBatch:
    data_root: str
    recording: str
    scene_name: str
    frame_count: int
    names: list
    model_name: str
    methods: dict                                 # method -> MethodFits
    cancelled: bool = False
    warnings: list = field(default_factory=list)

    @property
    def fitted(self) -> int:
        return sum(len(m.fits) for m in self.methods.values())


def _no_person_message(ds, recording: str, name: str, flags) -> str:
    flags = list(flags or [])
    if "no_keypoints" in flags and ({"empty_mask", "empty_scan", "no_depth"} & set(flags)):
        return (f"no person in frame {name} of {recording}: {ds.keypoints_path(recording, name)} has no keypoints "
                f"and {ds.mask_path(recording, name)} no body pixels")
    return ""


def _read_back(out: Path, recording: str, name: str) -> tuple[dict, dict, float, list]:
    """(params, metrics, seconds, flags) of a frame already in a results folder; the pkl is read
    without running code (``read_fit_params``: a planted file raises "not a results file")."""
    import json

    from ..core.data import read_fit_params
    from ..core.data.writer import fit_paths

    params = read_fit_params(Path(out) / recording / "results" / name)
    try:
        rec = json.loads(fit_paths(out, recording, name)["metrics"].read_text())
    except (OSError, ValueError):
        rec = {}
    return params, dict(rec.get("metrics") or {}), float((rec.get("timings") or {}).get("total") or 0.0), \
        list(rec.get("flags") or [])


def _external_outcomes(req: FitRequest, ds, rec: str, names: list, method: str, out, progress_at, should_stop):
    """Fit ``names`` with ``method`` in the preferences' external engine (``external.run_fit``):
    outcomes like ``fit_recording``'s (``result`` None: the fits are read back from ``out``)."""
    from types import SimpleNamespace as NS

    from ..core import paths
    from . import external

    overrides = [*QUALITY_OVERRIDES.get(req.quality, ()), *parse_overrides(req.overrides)]
    run = external.ExternalRun(python=req.external_python, data_root=str(ds.root), recording=rec, names=list(names),
                               method=method, out=Path(out), overrides=overrides,
                               body_model=req.body_model, model_path=(req.body_model_kwargs or {}).get("model_path"),
                               resume=req.resume, warm_start=req.warm_start)
    for o in external.run_fit(run, cache_dir=paths.cache_dir(), progress=progress_at, should_stop=should_stop):
        yield NS(name=o.name, status=o.status, result=None, message=o.message, flags=o.flags, warm=o.warm)


def _method_out(req: FitRequest, method: str):
    """The results folder of ``method`` (``out_dirs`` wins over ``out_root``), or None."""
    if req.out_dirs and method in req.out_dirs:
        return Path(req.out_dirs[method])
    if req.out_root:
        return Path(req.out_root) / method
    return None


def fit_work(req: FitRequest):
    """``work(progress, should_stop) -> FitBatch``: every method of ``req`` over its frames.

    In-process by default; with ``req.external_python`` each method's fit runs in that
    interpreter (``external.py``: ``fz fit`` in a child process, results read back from its
    output folder, a temporary one when the request names none), and only the rig is built here.

    Raises ``FZError`` (naming the file or the frame) when the dataset, recording, scene or
    frame selection is bad, when the external engine is unusable, or when no frame at all could
    be fitted (not when cancelled)."""

    def work(progress, should_stop) -> FitBatch:
        import shutil
        import tempfile

        import torch

        from ..core.body.rig import build_rig
        from ..core.errors import FitError, ParameterError
        from ..core.fit.api import FitRequest as EngineRequest
        from ..core.fit.api import fit_run, open_run
        from ..core.fit.scene_prep import prepare_scene

        ds = _dataset(req.data_root)
        rec = req.recording.strip() if req.recording else ""
        if not rec:
            raise ParameterError("set the recording in the FZ Fit panel")
        overrides = [*QUALITY_OVERRIDES.get(req.quality, ()), *parse_overrides(req.overrides)]
        runs = [open_run(EngineRequest(data=str(ds.root), recording=rec, method=m, frames=req.frames, names=req.names,
                                       out=str(_method_out(req, m)) if _method_out(req, m) else None,
                                       resume=req.resume, overwrite=req.overwrite, overrides=overrides,
                                       warm_start=req.warm_start), dataset=ds)
                for m in req.methods]
        all_names = ds.frames(rec)
        names = runs[0].names
        scene_name = ds.scene_name(rec)
        total = len(names) * len(req.methods)
        external = bool(req.external_python and req.external_python.strip())
        if external:
            from .external import check_python

            progress(0, total, f"checking the external engine {req.external_python}")
            check_python(req.external_python)
        progress(0, total, "loading the scene")
        scene = ds.load_scene(scene_name)
        if should_stop():
            return FitBatch(str(ds.root), rec, scene_name, len(all_names), names, "", {}, cancelled=True)
        progress(0, total, "loading the body model")
        model = load_model(req.body_model, req.body_model_kwargs, report=lambda text: progress(0, total, text))
        batch = FitBatch(str(ds.root), rec, scene_name, len(all_names), names, model.name, {})
        done = 0
        pos = {n: i for i, n in enumerate(names)}
        index_of = {n: i for i, n in enumerate(all_names)}
        scratch = []  # temporary results folders of external fits
        try:
            for method, run in zip(req.methods, runs):
                mf = MethodFits(method, run.config)
                batch.methods[method] = mf
                if should_stop():
                    batch.cancelled = True
                    break
                out = run.out
                if external:
                    if out is None:
                        out = Path(tempfile.mkdtemp(prefix="fz_fit_external_"))
                        scratch.append(out)
                    else:
                        mf.out = str(out)
                    base = done
                    outcomes = _external_outcomes(req, ds, rec, names, method, out,
                                                  lambda n, text, base=base: progress(base + n, total, text),
                                                  should_stop)
                else:
                    progress(done, total, f"{method}: preparing the scene")
                    prep = prepare_scene(scene, calibration=ds.calibration(), sdf_dim=run.config.scene.sdf_dim)
                    mf.out = str(out) if out is not None else None
                    outcomes = (e.outcome for e in fit_run(run, model, prep=prep, should_stop=should_stop)
                                if e.outcome is not None)
                for outcome in outcomes:
                    done += 1
                    idx = index_of[outcome.name]
                    if outcome.status == "fitted" and outcome.result is not None:
                        r = outcome.result
                        mf.fits.append(FrameFit(outcome.name, idx, {k: np.asarray(v, np.float32).reshape(1, -1)
                                                                    for k, v in r.params.items()},
                                                dict(r.metrics), float(r.timings.get("total", 0.0)),
                                                list(outcome.flags), bool(outcome.warm)))
                    elif outcome.status in ("fitted", "skipped"):  # read back: external, or resumed
                        params, metrics, seconds, flags = _read_back(out, rec, outcome.name)
                        mf.fits.append(FrameFit(outcome.name, idx, params, metrics, seconds, flags,
                                                bool(outcome.warm), status=outcome.status))
                    else:
                        msg = _no_person_message(ds, rec, outcome.name, outcome.flags) or \
                            f"frame {outcome.name} of {rec}: {outcome.message}" + \
                            (f" (flags: {', '.join(outcome.flags)})" if outcome.flags else "")
                        mf.failed.append((outcome.name, msg))
                    nxt = pos.get(outcome.name, len(names)) + 1
                    progress(done, total, f"{method}: {outcome.name} {outcome.status}"
                             + (f", next {names[nxt]}" if nxt < len(names) else ""))
                if should_stop():
                    batch.cancelled = True
                if mf.fits:
                    mf.fits.sort(key=lambda f: f.index)
                    mf.rig = build_rig(model, [{k: torch.as_tensor(v) for k, v in f.params.items()} for f in mf.fits])
                if batch.cancelled:
                    break
        finally:
            for folder in scratch:
                shutil.rmtree(folder, ignore_errors=True)
        if batch.fitted == 0 and not batch.cancelled:
            failures = [m for mf in batch.methods.values() for _, m in mf.failed]
            if len(failures) == 1:
                raise FitError(failures[0])
            raise FitError(f"none of the {len(names)} selected frame(s) of {rec} could be fitted; the first: "
                           + (failures[0] if failures else "no frames"))
        return batch

    return work


# -- regions -------------------------------------------------------------------------------------
@dataclass
class RegionsRequest:
    """The free zone and shadow volume of one frame. params: the selected fit's (1, n) params
    at that frame (the regions are centred on its root joint), or None (the scan centroid)."""

    data_root: str
    recording: str
    frame: str
    method: str = "fz-tsv"
    overrides: tuple = ()
    quality: str = "balanced"
    body_model: str = "anny"
    body_model_kwargs: dict = field(default_factory=dict)
    params: dict | None = None


@dataclass
class Regions:
    recording: str
    frame: str
    index: int
    centre: np.ndarray            # (3,) world frame
    centre_source: str            # 'fit' or 'scan'
    free_zone: np.ndarray         # (M, 3) float32 world frame
    shadow_volume: np.ndarray     # (K, 3) float32 world frame
    info: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)


def regions_work(req: RegionsRequest):
    """``work(progress, should_stop) -> Regions`` with the free-zone provider the config names
    (``make_provider``; the method's ``[freezone]`` table, or ``ours``' when it has none) and
    the truncated shadow volume (the method's ``[tsv]`` settings, or ``ours``')."""

    def work(progress, should_stop) -> Regions:
        import torch

        from ..core.errors import FitError, FZError
        from ..core.fit.scene_prep import prepare_scene
        from ..core.fit.shadow_volume import truncated_shadow_volume
        from ..core.freezone.from_config import make_provider

        ds = _dataset(req.data_root)
        ds.recording_dir(req.recording)
        progress(0, 4, "loading the frame")
        frame = ds.load_frame(req.recording, req.frame, with_color=False)
        scene = ds.load_scene(ds.scene_name(req.recording))
        cfg = method_config(req.method, req.quality, req.overrides)
        # a method without the TSV (smplify-d, prox-d) shows the paper method's regions
        shown = cfg if cfg.tsv.use else method_config("fz-tsv", req.quality, req.overrides)
        fz_cfg, tsv_cfg = shown.freezone, shown.tsv
        progress(1, 4, "preparing the scene")
        prep = prepare_scene(scene, calibration=ds.calibration(), sdf_dim=cfg.scene.sdf_dim)
        scan = np.asarray(frame.scan_world, np.float64).reshape(-1, 3)
        warnings = []
        vertices = None
        if req.params:
            model = load_model(req.body_model, req.body_model_kwargs)
            with torch.no_grad():
                out = model(**{k: torch.as_tensor(np.asarray(v, np.float32)).reshape(1, -1) for k, v in req.params.items()})
            centre = out.joints[0, 0].double().numpy()
            vertices = out.vertices[0]
            source = "fit"
        else:
            if len(scan) == 0:
                raise FZError(f"no person in frame {req.frame} of {req.recording}: {ds.mask_path(req.recording, req.frame)} "
                              "has no body pixels, so there is no scan to centre the regions on (select a fitted body)")
            centre = scan.mean(0)
            source = "scan"
        if should_stop():
            return Regions(req.recording, req.frame, frame.index, centre, source, np.zeros((0, 3), np.float32),
                           np.zeros((0, 3), np.float32), warnings=["cancelled"])
        progress(2, 4, "free zone")
        provider = make_provider(fz_cfg)
        zone = provider.compute(centre, frame, prep, vertices)
        progress(3, 4, "shadow volume")
        tsv = np.zeros((0, 3), np.float32)
        if len(scan):
            try:
                tsv = truncated_shadow_volume(scan, prep.camera.center_world, None, None,
                                              n_points=tsv_cfg.n_points, max_len=tsv_cfg.max_len,
                                              step=tsv_cfg.step, rng=cfg.seed, raycaster=prep.raycaster)
            except FitError as e:
                warnings.append(f"no shadow volume: {e}")
        else:
            warnings.append(f"no shadow volume: frame {req.frame} has an empty scan")
        info = {"free_zone": dict(zone.info), "provider": type(provider).__name__,
                "grid_spacing": fz_cfg.size / max(fz_cfg.dim - 1, 1)}
        progress(4, 4, "done")
        return Regions(req.recording, req.frame, frame.index, np.asarray(centre, np.float64),
                       source, np.asarray(zone.points, np.float32).reshape(-1, 3), np.asarray(tsv, np.float32).reshape(-1, 3),
                       info, warnings)

    return work


# -- export -------------------------------------------------------------------------------------
def frame_record(method: str, recording: str, frame: str, metrics: dict, seconds: float, flags) -> dict:
    """The metrics JSON of an exported frame (the keys ``fz fit`` writes that a body keeps)."""
    return {"method": method, "recording": recording, "frame": frame, "status": "ok", "flags": list(flags),
            "metrics": {k: (None if v is None or (isinstance(v, float) and not math.isfinite(v)) else v)
                        for k, v in metrics.items()},
            "timings": {"total": float(seconds)}, "source": "FZ Fit Blender export"}


def write_prox_results(out, recording: str, method: str, frames: list, body_model: str = "anny",
                       body_model_kwargs: dict | None = None, progress=None) -> list[Path]:
    """PROX-layout results (``write_fit``: pkl, world-frame mesh, metrics json) of stored fits.

    frames: (name, params {k: (1, n)}, metrics, seconds, flags) per frame. The meshes are the
    body model's own vertices for the params (``model(**params)``). Returns the pkl paths."""
    import torch

    from ..core.data import write_fit

    model = load_model(body_model, body_model_kwargs)
    faces = model.faces.numpy()
    paths = []
    for i, (name, params, metrics, seconds, flags) in enumerate(frames):
        with torch.no_grad():
            out_body = model(**{k: torch.as_tensor(np.asarray(v, np.float32)).reshape(1, -1) for k, v in params.items()})
        written = write_fit(out, recording, name, params, out_body.vertices[0].numpy(), faces,
                            frame_record(method, recording, name, metrics, seconds, flags), model.name, overwrite=True)
        paths.append(written["pkl"])
        if progress is not None:
            progress(i + 1, len(frames), name)
    return paths


def write_params_npz(path, payload: dict) -> Path:
    """An ``.npz`` of the arrays in ``payload`` (written atomically)."""
    import io

    from ..core.data import atomic_write_bytes

    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in payload.items()})
    atomic_write_bytes(Path(path), buf.getvalue())
    return Path(path)


def color_image(data_root: str, recording: str, frame: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB colour image of a frame, mirrored like PROX's calibration (as the
    camera sees it)."""
    from ..core.data import read_color_image

    return read_color_image(_dataset(data_root).color_path(recording, frame))


def frame_names(data_root: str, recording: str) -> list[str]:
    ds = _dataset(data_root)
    return ds.frames(recording)


def camera_of(data_root: str, recording: str):
    """(cam2world (4, 4), colour intrinsics) of a recording's scene."""
    ds = _dataset(data_root)
    return ds.cam2world(ds.scene_name(recording)), ds.calibration().color_intrinsics
