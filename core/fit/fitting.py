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
from ..threads import torch_threads
from . import init as fit_init
from .freezone import make_provider
from .optimizer import run_stage
from .stages import Energy, make_context
from .zone_schedule import ZoneSchedule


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
    next_zone: object = field(default=None, repr=False)  # zone_schedule.PendingZone for the next frame

    def torch_params(self) -> dict:
        """The parameters as (1, n) torch tensors (e.g. to warm-start the next frame)."""
        return {k: torch.as_tensor(v).clone() for k, v in self.params.items()}


def _add(flags: list, flag: str) -> None:
    if flag not in flags:
        flags.append(flag)


def _stage_list(cfg: dict, warm: bool) -> list[tuple[int, dict]]:
    stages = cfg["stages"]
    if warm:
        idx = cfg.get("warm_start", {}).get("stages", list(range(len(stages))))
        return [(i, stages[i]) for i in idx if -len(stages) <= i < len(stages)]
    return list(enumerate(stages))


def _compute_tsv(ctx, frame, prep, cfg, rng):
    from .shadow_volume import truncated_shadow_volume
    from ..geometry.nearest import NearestIndex

    tc = cfg.get("tsv", {})
    if not tc.get("use", False) or len(frame.scan_world) == 0:
        return
    try:
        pts = truncated_shadow_volume(frame.scan_world, prep.camera.center_world, None, None,
                                      n_points=int(tc.get("n_points", 1024)), max_len=float(tc.get("max_len", 0.1)),
                                      step=float(tc.get("step", 0.01)), rng=rng, raycaster=prep.raycaster)
    except FitError:
        _add(ctx.flags, "no_tsv")
        return
    n = int(tc.get("max_points", 0) or 0)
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


def _weights_fz(st: dict) -> bool:
    return float(st.get("weights", {}).get("fz", 0.0)) != 0.0


def _run_stage(ctx, model, cfg, st, params, zones, warm, flags, ahead=None):
    """One stage on ``params`` (modified in place): free zone if weighted (``zones``: the fit's
    ``ZoneSchedule``), energy, L-BFGS. ``ahead``: None or ``"stage"`` (an FZ stage follows: build
    its zone ahead)."""
    t0 = time.perf_counter()
    ocfg = cfg["optim"]
    weights = dict(st.get("weights", {}))
    name = st.get("name", "stage")
    zone, ctx.freezone = ctx.freezone, None
    if _weights_fz(st):
        with torch.no_grad():
            out = model(**params)
        ctx.freezone = zones.zone_for(name, out.joints[0, 0].numpy(), out.vertices[0], zone)
        if ctx.freezone.field is None:
            _add(flags, "empty_free_zone")
            ctx.freezone = None
    energy = Energy(ctx, weights, params)
    frozen = set(cfg.get("warm_start", {}).get("freeze", [])) if warm else set()
    names = [n for n in st.get("optimise", []) if n in params and n not in frozen]
    default_outer = cfg.get("warm_start", {}).get("max_outer", ocfg.get("max_outer", 3)) if warm else ocfg.get("max_outer", 3)
    refresh = energy.refresh
    if ahead is not None:
        def refresh():
            energy.refresh()
            root, verts = energy.last_root_vertices
            zones.look_ahead(root.numpy(), verts, ctx.freezone if _weights_fz(st) else None)
    rep = run_stage([params[n] for n in names], energy, refresh=refresh,
                    max_outer=int(st.get("max_outer", default_outer)),
                    max_iter=int(st.get("max_iter", ocfg.get("max_iter", 10))),
                    history=int(ocfg.get("history", 100)), lr=float(ocfg.get("lr", 1.0)),
                    rel_tol=float(ocfg.get("rel_tol", 1e-4)),
                    divergence_factor=float(ocfg.get("divergence_factor", 100.0)))
    for n in names:
        params[n].requires_grad_(False)
    return rep, energy, time.perf_counter() - t0


def _record(timings, stages_run, st, i, rep, energy, seconds, flags):
    name = st.get("name", str(i))
    if rep.stopped == "diverged":
        _add(flags, "diverged")
    timings["stages"][name] = timings["stages"].get(name, 0.0) + seconds
    timings["evaluations"][name] = timings["evaluations"].get(name, 0) + energy.evaluations
    for k, v in energy.term_seconds.items():
        timings["terms"][k] = timings["terms"].get(k, 0.0) + v
    stages_run.append({"name": name, "losses": rep.losses, "stopped": rep.stopped,
                       "evaluations": rep.evaluations, "terms": energy.last_terms})


def fit_frame(frame, scene_prep, model, config: dict, init: dict | None = None,
              freezone_provider=None, next_frame=None, zone=None) -> FitResult:
    """Fit ``model`` to ``frame``: see ``_fit_frame``; runs with ``optim.threads`` torch threads."""
    with torch_threads(int(config.get("optim", {}).get("threads", 1) or 0)):
        return _fit_frame(frame, scene_prep, model, config, init, freezone_provider, next_frame, zone)


def _fit_frame(frame, scene_prep, model, config: dict, init: dict | None = None,
               freezone_provider=None, next_frame=None, zone=None) -> FitResult:
    """Fit ``model`` to ``frame`` (a ``core.data.Frame``) in the scene of ``scene_prep``.

    config: a method config (``config.load_config``). init: (1, n) torch parameters of a previous
    fit to warm-start from (the init stage is skipped and only ``warm_start.stages`` run).
    freezone_provider: a ``FreeZoneProvider`` (default: from the ``[freezone]`` table).
    next_frame: the frame a sequence fits next, warm-started from this fit: with
    ``freezone.prefetch`` its first free zone is started in the background from this fit's final
    body as soon as the fit ends, and returned as ``result.next_zone``, to pass as that fit's
    ``zone`` (``zone_schedule.py``; it is the zone that fit would build itself, only earlier).
    zone: the ``next_zone`` of the previous frame's fit, or None.
    Never raises on bad data: problems become flags (see the module docstring).
    """
    t_start = time.perf_counter()
    cfg = config
    rng = np.random.default_rng(int(cfg.get("seed", 0)))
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
        provider = freezone_provider or make_provider(cfg.get("freezone", {}))
        zones = ZoneSchedule(provider, cfg.get("freezone", {}), frame, scene_prep, timings, handed=zone)
        warm = init is not None and "warm_start" in timings
        stage_list = _stage_list(cfg, warm)
        if warm and any(_weights_fz(st) for _, st in stage_list):
            with torch.no_grad():
                start = model(**params)
            zones.start_first(start.joints[0, 0].numpy(), start.vertices[0])
        candidates = stages_run[-1].pop("candidates", []) if stages_run and stages_run[-1]["name"] == "init" else []
        if len(candidates) > 1 and stage_list:
            # the init's candidates (a start and its flip, ...) race on the first stage: each runs
            # ``init.screen_iter`` L-BFGS iterations of it (0: the whole stage), the lowest energy
            # wins and runs the whole stage from there
            i, st = stage_list[0]
            screen = int(cfg.get("init", {}).get("screen_iter", 0) or 0)
            st_race = dict(st, max_outer=1, max_iter=screen) if screen > 0 else st
            results = []
            for q in candidates:
                q = {k: v.detach().clone() for k, v in q.items()}
                rep, energy, dt = _run_stage(ctx, model, cfg, st_race, q, zones, warm, flags)
                results.append((rep.losses[-1], q, rep, energy, dt))
            results.sort(key=lambda t: t[0])
            _, params, rep, energy, dt = results[0]
            race_seconds = sum(r[4] for r in results)
            if screen > 0:
                rep2, energy2, dt2 = _run_stage(ctx, model, cfg, st, params, zones, warm, flags)
                for r in results:  # the race's cost counts for the stage
                    energy2.evaluations += r[3].evaluations
                    for k, v in r[3].term_seconds.items():
                        energy2.term_seconds[k] = energy2.term_seconds.get(k, 0.0) + v
                rep2.losses = [rep.losses[0]] + rep2.losses
                rep, energy, race_seconds = rep2, energy2, race_seconds + dt2
            _record(timings, stages_run, st, i, rep, energy, race_seconds, flags)
            stages_run[-1]["candidate_losses"] = [r[0] for r in results]
            stage_list = stage_list[1:]
        try:
            for pos, (i, st) in enumerate(stage_list):
                ahead = "stage" if pos + 1 < len(stage_list) and _weights_fz(stage_list[pos + 1][1]) else None
                rep, energy, dt = _run_stage(ctx, model, cfg, st, params, zones, warm, flags, ahead)
                _record(timings, stages_run, st, i, rep, energy, dt, flags)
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
                and any(_weights_fz(st) for _, st in _stage_list(cfg, True))):
            next_zone = zones.build_next(next_frame, out.joints[0, 0].numpy(), verts)
        if result.status == "ok":
            result.metrics = _metrics(scene_prep, frame, result.vertices, result.internal_points)
    timings["total"] = time.perf_counter() - t_start
    result.timings = timings
    result.next_zone = next_zone
    return result
