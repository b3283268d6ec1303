"""``fit_frame``: one RGB-D frame -> a fitted body, by the staged optimisation of a method config.

Flow: frame context (keypoints, subsampled scan, TSV) -> initial orientation / translation (or the
warm start) -> the config's stages, each an ``Energy`` minimised by ``run_stage``; every stage
that weights the FZ term gets its free zone from the fit's ``ZoneSchedule`` (``zone_schedule.py``:
reused while the root stays put, built ahead on the second core) -> final body, metrics,
timings, flags.

Flags (``FitResult.flags``): the frame's own (``no_keypoints``, ``empty_scan``, ...), the scene's
(``scene_mesh_holes``), and the fit's: ``no_depth`` (fitted to 2D only), ``no_2d`` (fitted to
depth only), ``diverged`` (a stage was stopped and its last good parameters kept),
``outside_scene`` (the body ended more than 1 m outside the scene bounds), ``failed`` (nothing to
fit: no keypoints and no scan; the result holds the initial body and must not be trusted).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ..body.volume_points import internal_points
from ..errors import FitError
from ..freezone.from_config import make_provider
from ..threads import torch_threads
from . import init as fit_init
from .config_schema import MethodConfig, StageConfig
from .energy import Energy, make_context
from .optimizer import run_stage
from .zone_schedule import PendingZone, ZoneSchedule


@dataclass
class FitResult:
    """A fitted frame. World frame, metres.

    params: name -> (1, n) float32 numpy (global_orient, transl, body_pose, betas).
    vertices (V, 3), joints (J, 3), body25 (25, 3), internal_points (P, 3): float32 numpy.
    metrics: pm (mm), pm_sq (1e-3 m^2), nc, vnc (0..1), final loss and its terms.
    timings: seconds per stage ('init', stage names, 'prep', 'total') and per term
    ('terms': forward seconds summed over evaluations), evaluation counts.
    flags: see the module docstring. status: 'ok' or 'failed'.
    """

    params: dict
    vertices: np.ndarray
    joints: np.ndarray
    body25: np.ndarray
    internal_points: np.ndarray
    metrics: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    flags: list = field(default_factory=list)
    status: str = "ok"
    stages: list = field(default_factory=list)

    def torch_params(self) -> dict:
        """The parameters as (1, n) torch tensors (e.g. to warm-start the next frame)."""
        return {k: torch.as_tensor(v).clone() for k, v in self.params.items()}


def _add(flags: list, flag: str) -> None:
    if flag not in flags:
        flags.append(flag)


def _compute_tsv(ctx, frame, prep, cfg, rng):
    from ..geometry.nearest import NearestIndex
    from .shadow_volume import truncated_shadow_volume

    tc = cfg.tsv
    if not tc.use or len(frame.scan_world) == 0:
        return
    try:
        pts = truncated_shadow_volume(frame.scan_world, prep.camera.center_world, None, None,
                                      n_points=tc.n_points, max_len=tc.max_len, step=tc.step, rng=rng,
                                      raycaster=prep.raycaster)
    except FitError:
        _add(ctx.flags, "no_tsv")
        return
    n = tc.max_points
    if n and len(pts) > n:
        pts = pts[np.sort(rng.choice(len(pts), n, replace=False))]
    if len(pts):
        ctx.tsv = torch.as_tensor(pts)
        ctx.tsv_index = NearestIndex(pts)


def _metrics(prep, frame, verts, ipts) -> dict:
    from ..metrics import frame_metrics

    scan = np.asarray(frame.scan_world, np.float64).reshape(-1, 3)
    scan = scan[np.isfinite(scan).all(1)]
    m = frame_metrics(pred_vertices=verts, scan_points=scan if len(scan) else None, sdf=prep.sdf_np,
                      internal_points=ipts)
    return m


def _weights_fz(st: StageConfig) -> bool:
    return float(st.weights.get("fz", 0.0)) != 0.0


def _run_stage(ctx, model, cfg: MethodConfig, name: str, st: StageConfig, params, zones, warm, flags,
               ahead=None, race_iter: int = 0):
    """One stage on ``params`` (modified in place): free zone if weighted (``zones``: the fit's
    ``ZoneSchedule``), energy, L-BFGS. ``ahead``: None or ``"stage"`` (an FZ stage follows: build
    its zone ahead). race_iter > 0: one outer step of that many iterations (the init's candidates racing)."""
    t0 = time.perf_counter()
    ocfg = cfg.optim
    weights = dict(st.weights)
    zone, ctx.freezone = ctx.freezone, None
    if _weights_fz(st):
        with torch.no_grad():
            out = model(**params)
        ctx.freezone = zones.zone_for(name, out.joints[0, 0].numpy(), out.vertices[0], zone)
        if ctx.freezone.field is None:
            _add(flags, "empty_free_zone")
            ctx.freezone = None
    energy = Energy(ctx, weights, params)
    frozen = set(cfg.warm_start.freeze) if warm else set()
    names = [n for n in st.optimise if n in params and n not in frozen]
    default_outer = cfg.warm_start.max_outer if warm else ocfg.max_outer
    max_outer = st.max_outer if st.max_outer is not None else default_outer
    max_iter = st.max_iter if st.max_iter is not None else ocfg.max_iter
    if race_iter > 0:
        max_outer, max_iter = 1, race_iter
    refresh = energy.refresh
    if ahead is not None:
        def refresh():
            energy.refresh()
            root, verts = energy.last_root_vertices
            zones.look_ahead(root.numpy(), verts, ctx.freezone if _weights_fz(st) else None)
    rep = run_stage([params[n] for n in names], energy, refresh=refresh, max_outer=max_outer,
                    max_iter=max_iter, history=ocfg.history, lr=ocfg.lr, rel_tol=ocfg.rel_tol,
                    divergence_factor=ocfg.divergence_factor)
    for n in names:
        params[n].requires_grad_(False)
    return rep, energy, time.perf_counter() - t0


def _record(timings, stages_run, name, rep, energy, seconds, flags):
    if rep.stopped == "diverged":
        _add(flags, "diverged")
    timings["stages"][name] = timings["stages"].get(name, 0.0) + seconds
    timings["evaluations"][name] = timings["evaluations"].get(name, 0) + energy.evaluations
    for k, v in energy.term_seconds.items():
        timings["terms"][k] = timings["terms"].get(k, 0.0) + v
    stages_run.append({"name": name, "losses": rep.losses, "stopped": rep.stopped,
                       "evaluations": rep.evaluations, "terms": energy.last_terms})


def fit_frame(frame, scene_prep, model, config: MethodConfig, init: dict | None = None,
              freezone_provider=None) -> FitResult:
    """Fit ``model`` to ``frame`` (a ``core.data.Frame``) in the scene of ``scene_prep``.

    config: a method config (``config.load_config``). init: (1, n) torch parameters of a
    previous fit to warm-start from (the init stage is skipped and only ``warm_start.stages``
    run). freezone_provider: a ``FreeZoneProvider`` (default: from the ``[freezone]`` table).
    Never raises on bad data: problems become flags (see the module docstring). Sequences go
    through ``batch.fit_recording``, which also builds each next frame's free zone ahead.
    """
    return fit_frame_in_sequence(frame, scene_prep, model, config, init, freezone_provider)[0]


def fit_frame_in_sequence(frame, scene_prep, model, config: MethodConfig, init: dict | None = None,
                          freezone_provider=None, next_frame=None, zone=None) -> tuple[FitResult, PendingZone | None]:
    """``fit_frame`` for a sequence fitter: (result, the next frame's pending zone or None).

    next_frame: the frame fitted next, warm-started from this fit: with ``freezone.prefetch``
    its first free zone is started in the background from this fit's final body as soon as the
    fit ends (``zone_schedule.py``; it is the zone that fit would build itself, only earlier).
    zone: what the previous frame's call returned for this frame.
    Runs with ``optim.threads`` torch threads.
    """
    with torch_threads(config.optim.threads):
        return _fit_frame(frame, scene_prep, model, config, init, freezone_provider, next_frame, zone)


def _fit_frame(frame, scene_prep, model, config: MethodConfig, init, freezone_provider, next_frame, zone):
    t_start = time.perf_counter()
    cfg = config
    rng = np.random.default_rng(cfg.seed)
    flags = [f for f in list(frame.flags) + list(scene_prep.flags)]
    timings: dict = {"stages": {}, "terms": {}, "evaluations": {}}
    t0 = time.perf_counter()
    ctx = make_context(frame, scene_prep, model, cfg, flags, rng)
    if ctx.keypoints is None:
        _add(flags, "no_2d")
    if ctx.scan_index is None:
        _add(flags, "no_depth")
    _compute_tsv(ctx, frame, scene_prep, cfg, rng)
    timings["stages"]["prepare"] = time.perf_counter() - t0
    base = model.zero_params(1)
    stages_run = []
    next_zone, zones = None, None
    if ctx.keypoints is None and ctx.scan_index is None:
        _add(flags, "failed")
        params, status = base, "failed"
        with torch.no_grad():
            params = fit_init._init_params(model, np.eye(3), np.zeros(3), base)
    else:
        status = "ok"
        t0 = time.perf_counter()
        if init is not None:
            params = {k: torch.as_tensor(v, dtype=torch.float32).detach().clone().reshape(1, -1)
                      for k, v in init.items() if k in base}
            for k in base:
                params.setdefault(k, base[k])
            if not all(torch.isfinite(v).all() for v in params.values()):
                params = None
            else:
                timings["warm_start"] = True
        else:
            params = None
        if params is None:
            params, info = fit_init.initialise(ctx, frame, base)
            timings["stages"]["init"] = time.perf_counter() - t0
            stages_run.append({"name": "init", **{k: v for k, v in info.items() if k != "target"}})
        warm = init is not None and "warm_start" in timings
        stage_list = cfg.stage_list(warm)
        uses_zone = any(_weights_fz(st) for st in cfg.stages.values())
        provider = freezone_provider or (make_provider(cfg.freezone) if uses_zone else None)
        zones = ZoneSchedule(provider, cfg.freezone, frame, scene_prep, timings, handed=zone, enabled=uses_zone)
        if warm and any(_weights_fz(st) for _, st in stage_list):
            with torch.no_grad():
                start = model(**params)
            zones.start_first(start.joints[0, 0].numpy(), start.vertices[0])
        candidates = stages_run[-1].pop("candidates", []) if stages_run and stages_run[-1]["name"] == "init" else []
        if len(candidates) > 1 and stage_list:
            # the init's candidates (a start and its flip, ...) race on the first stage: each runs
            # ``init.screen_iter`` L-BFGS iterations of it (0: the whole stage), the lowest energy
            # wins and runs the whole stage from there
            name, st = stage_list[0]
            screen = cfg.init.screen_iter
            results = []
            for q in candidates:
                q = {k: v.detach().clone() for k, v in q.items()}
                rep, energy, dt = _run_stage(ctx, model, cfg, name, st, q, zones, warm, flags, race_iter=screen)
                results.append((rep.losses[-1], q, rep, energy, dt))
            results.sort(key=lambda t: t[0])
            _, params, rep, energy, dt = results[0]
            race_seconds = sum(r[4] for r in results)
            if screen > 0:
                rep2, energy2, dt2 = _run_stage(ctx, model, cfg, name, st, params, zones, warm, flags)
                for r in results:  # the race's cost counts for the stage
                    energy2.evaluations += r[3].evaluations
                    for k, v in r[3].term_seconds.items():
                        energy2.term_seconds[k] = energy2.term_seconds.get(k, 0.0) + v
                rep2.losses = [rep.losses[0]] + rep2.losses
                rep, energy, race_seconds = rep2, energy2, race_seconds + dt2
            _record(timings, stages_run, name, rep, energy, race_seconds, flags)
            stages_run[-1]["candidate_losses"] = [r[0] for r in results]
            stage_list = stage_list[1:]
        try:
            for pos, (name, st) in enumerate(stage_list):
                ahead = "stage" if pos + 1 < len(stage_list) and _weights_fz(stage_list[pos + 1][1]) else None
                rep, energy, dt = _run_stage(ctx, model, cfg, name, st, params, zones, warm, flags, ahead)
                _record(timings, stages_run, name, rep, energy, dt, flags)
        finally:
            zones.close()
    with torch.no_grad():
        out = model(**params)
        verts = out.vertices[0]
        ipts = internal_points(verts[None], model.volume_pairs)[0] if len(model.volume_pairs) else verts
    p_np = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in params.items()}
    result = FitResult(params=p_np, vertices=verts.numpy().astype(np.float32),
                       joints=out.joints[0].numpy().astype(np.float32), body25=out.body25[0].numpy().astype(np.float32),
                       internal_points=ipts.numpy().astype(np.float32), flags=flags, status=status,
                       stages=stages_run)
    finite = all(np.isfinite(v).all() for v in p_np.values()) and np.isfinite(result.vertices).all()
    if not finite:
        _add(flags, "failed")
        _add(flags, "diverged")
        result.status = "failed"
    else:
        if not scene_prep.inside_bounds(out.joints[0, 0].numpy(), margin=1.0):
            _add(flags, "outside_scene")
        if (zones is not None and next_frame is not None and result.status == "ok" and "diverged" not in flags
                and any(_weights_fz(st) for _, st in cfg.stage_list(warm=True))):
            next_zone = zones.build_next(next_frame, out.joints[0, 0].numpy(), verts)
        if result.status == "ok":
            result.metrics = _metrics(scene_prep, frame, result.vertices, result.internal_points)
    timings["total"] = time.perf_counter() - t_start
    result.timings = timings
    return result, next_zone
