"""``fit_frame``: one RGB-D frame -> a fitted body, by the staged optimisation of a method config.

Flow: frame context (keypoints, subsampled scan, TSV) -> initial orientation / translation (or the
warm start) -> the config's stages, each an ``Energy`` minimised by ``run_stage``; every stage
that weights the FZ term gets its free zone from the fit's ``ZoneSchedule`` (``zone_schedule.py``:
reused while the root stays put, built ahead on the second core) -> final body, metrics,
timings, flags.

Flags (``FitResult.flags``): the frame's own (``no_keypoints``, ``empty_scan``, ...), the scene's
(``scene_mesh_holes``), and the fit's: ``no_depth`` (fitted to 2D only), ``no_2d`` (fitted to
depth only), ``diverged`` (a stage was stopped and its last good parameters kept),
``outside_scene`` (the body ended more than 1 m outside the scene bounds), ``implausible`` (no
hypothesis ended inside the human range, ``plausibility.py``; the lowest-energy body is kept),
``unsupported`` (no hypothesis rests on the scene: the written body floats above it or has sunk
into it, ``plausibility.check_support``; a human-range body, so not ``implausible``),
``recovered`` (a warm-started fit went wrong and a fresh start replaced it), ``keypoints_mirrored``
(the fit used the detected keypoints with left and right exchanged: the detector mirrored the
person, ``keypoint_labels.py``), ``limbs_swapped`` (the fit exchanged the labels of one limb
pair, the arms or the legs: in a warm frame the previous fit's body agreed with them exchanged,
and so did the frame's own energy, ``diagnostics['limb_labels']``; in a cold frame they beat the
mirrored labels, or the chosen body held that pair crossed over its midline,
``diagnostics['hypotheses']['limb_labels']``), ``other_person`` (the mask could not tell
the frame's people apart, and a warm-started fit took the one its previous body agrees with
rather than the most confident), ``failed`` (nothing to fit: no keypoints and no scan; the
result holds the initial body and must not be trusted).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import torch

from ..body.base import BODY25_NAMES
from ..body.volume_points import internal_points
from ..errors import FitError
from ..freezone.from_config import make_provider
from ..threads import torch_threads
from . import init as fit_init
from .config_schema import MethodConfig, StageConfig
from .energy import Energy, make_context
from .keypoint_labels import (
    LIMBS,
    crossed_limbs,
    keypoint_error_px,
    labels,
    limbs_to_swap,
    mirror_keypoints,
    previous_body_prefers_mirrored,
    set_labels,
)
from .optimizer import run_stage
from .plausibility import check_body, check_support, support_distances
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
    diagnostics: what the fit decided on the way: 'scan_clean' (``scan_clean.clean_scan``'s counts),
    'hypotheses' (the starts tried and their energies), 'plausibility' (why the body is
    implausible, support included), 'support' (the written body's ``gap_m`` to the scene and
    ``sink_m`` into it, ``plausibility.support_distances``), 'recovery'.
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
    diagnostics: dict = field(default_factory=dict)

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
    scan = ctx.scan_clean if ctx.scan_clean is not None else frame.scan_world
    if not tc.use or len(scan) == 0:
        return
    try:
        pts = truncated_shadow_volume(scan, prep.camera.center_world, None, None,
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


def _metrics(prep, scan, verts, ipts) -> dict:
    """PM against ``scan`` (the cleaned scan, (M, 3) world), NC / VNC against the scene."""
    from ..metrics import frame_metrics

    scan = np.asarray(scan, np.float64).reshape(-1, 3)
    scan = scan[np.isfinite(scan).all(1)]
    m = frame_metrics(pred_vertices=verts, scan_points=scan if len(scan) else None, sdf=prep.sdf_np,
                      internal_points=ipts)
    return m


def _weights_fz(st: StageConfig) -> bool:
    return float(st.weights.get("fz", 0.0)) != 0.0


def _run_stage(ctx, model, cfg: MethodConfig, name: str, st: StageConfig, params, zones, warm, flags,
               ahead=None, race_iter: int = 0, freeze: tuple = ()):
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
    energy = Energy(ctx, weights, params, sunk_visible=st.sunk_visible)
    frozen = (set(cfg.warm_start.freeze) if warm else set()) | set(freeze)
    wanted = list(st.optimise)
    if ctx.scan_index is not None:   # the depth terms place the body: these move as well
        wanted += [n for n in st.optimise_with_scan if n not in wanted]
    names = [n for n in wanted if n in params and n not in frozen]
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
    if rep.stopped == "diverged" and rep.losses:
        with torch.no_grad():  # the terms of the parameters kept, not of the step that was undone
            energy()
    return rep, energy, time.perf_counter() - t0


def _record(timings, stages_run, name, rep, energy, seconds, flags):
    if rep.stopped == "diverged":
        _add(flags, "diverged")
    timings["stages"][name] = timings["stages"].get(name, 0.0) + seconds
    timings["evaluations"][name] = timings["evaluations"].get(name, 0) + energy.evaluations
    for k, v in energy.term_seconds.items():
        timings["terms"][k] = timings["terms"].get(k, 0.0) + v
    stages_run.append(_stage_record(name, rep, energy))


def _stage_record(name, rep, energy) -> dict:
    """A stage's entry in ``FitResult.stages``: its losses, how it stopped, its evaluations, the
    final (unweighted) terms and ``choice``, the final loss less the weighted terms of
    ``init.choose_without`` (the energy that chooses between finished bodies)."""
    loss = float(rep.losses[-1]) if rep.losses else float("inf")
    left_out = sum(energy.w.get(k, 0.0) * energy.last_terms.get(k, 0.0) for k in energy.ctx.cfg.init.choose_without)
    choice = loss - left_out
    return {"name": name, "losses": rep.losses, "stopped": rep.stopped, "evaluations": rep.evaluations,
            "terms": energy.last_terms, "choice": choice if np.isfinite(choice) else float("inf")}


def _choice(records: list, whole: bool = False) -> float:
    """The choice energy (``_stage_record``) of a fit's last stage record, or with ``whole`` its
    final loss (the whole energy); inf when there is none."""
    last = records[-1] if records else {}
    if whole:
        return float(last["losses"][-1]) if last.get("losses") else float("inf")
    return float(last.get("choice", float("inf")))


def _schedule(ctx, model, cfg, stage_list, params, zones, warm, timings, records, flags, freeze=(),
              stop=None) -> int:
    """Run ``stage_list`` on ``params`` (in place), appending a record per stage to ``records``.
    ``stop(record)``, when given, is asked after the first stage (when more follow) whether to
    stop there. Returns how many stages ran."""
    for pos, (name, st) in enumerate(stage_list):
        ahead = "stage" if pos + 1 < len(stage_list) and _weights_fz(stage_list[pos + 1][1]) else None
        rep, energy, dt = _run_stage(ctx, model, cfg, name, st, params, zones, warm, flags, ahead, freeze=freeze)
        _record(timings, records, name, rep, energy, dt, flags)
        if stop is not None and pos == 0 and len(stage_list) > 1 and stop(records[-1]):
            return 1
    return len(stage_list)


def _weighed(choice: float, exception: bool, ratio: float) -> float:
    """A choice energy as the hypotheses compare it: labels other than the detected ones
    (``exception``: mirrored, or with a limb pair exchanged by ``_exchange_limbs``) are the
    exception, so their energy is divided by ``ratio`` (``init.mirror_energy_ratio``)."""
    return choice / ratio if exception else choice


class _Finished(NamedTuple):
    """A start that ran the whole schedule (``_fit_hypotheses``)."""

    choice: float           # the last stage's choice energy (``_stage_record``)
    label: str              # which start
    params: dict            # its final parameters
    mirrored: bool          # fitted to the keypoints with left and right exchanged
    records: list           # its stage records
    flags: list             # its stages' flags
    out_of_range: list      # why it is outside the human range (``check_body``; empty: it is not)
    unsupported: list       # why it does not rest on the scene (``check_support``; empty: it does)
    limbs: tuple = ()       # limb pairs (``keypoint_labels.LIMBS``) exchanged on top (``ctx.limb_swaps``)
    exchanged: bool = False  # ``limbs`` were exchanged after the mirrored labels won: weighed like them
    from_rest: bool = False  # ``limbs`` were refitted from a start other than the body as it was (``_pair_starts``)

    @property
    def plausible(self) -> bool:
        return not (self.out_of_range or self.unsupported)

    def weighed(self, ratio: float) -> float:
        """``_weighed`` of this body's choice energy."""
        return _weighed(self.choice, self.mirrored or self.exchanged, ratio)


def _fit_hypotheses(ctx, model, cfg: MethodConfig, stage_list, params, candidates, zones, warm, flags,
                    timings, stages_run, diagnostics, freeze: tuple = ()) -> dict:
    """The schedule from several starts (docs/method.md, section D: hypotheses): every candidate
    of the init (``[(label, params, mirrored)]``, ``mirrored``: the start's keypoints have left
    and right exchanged, ``keypoint_labels.py``; none: ``params`` alone) runs ``init.screen_iter``
    iterations of the first stage (0: the whole stage); the ``init.keep`` lowest, and the
    lowest with mirrored labels (``_kept_starts``), run the whole schedule (one whose first stage
    ends over ``init.prune_ratio`` times the lowest of those before it stops there, and
    finishes only when no finished body is plausible); the one
    with the lowest choice energy (the last stage's final energy, the method's whole energy less
    the terms of ``init.choose_without``; a mirrored one's divided by
    ``init.mirror_energy_ratio``) among the plausible ones wins (``plausibility.py``: inside the
    human range and resting on the scene). No plausible one: the lowest, flagged ``implausible``
    when it is outside the human range and ``unsupported`` when it floats above or has sunk
    into the scene. Returns the chosen params (``ctx``
    keeps the chosen start's labels); its stage records join ``stages_run``."""
    if not stage_list:
        return params
    icfg = cfg.init
    starts = candidates if candidates else [("start", params, ctx.labels_mirrored)]
    name0, st0 = stage_list[0]
    screen = icfg.screen_iter
    raced = []
    if len(starts) > 1:
        for label, q, mirrored in starts:
            q = {k: v.detach().clone() for k, v in q.items()}
            fl: list = []
            loss, rep, energy = _race(ctx, model, cfg, stage_list[0], q, mirrored, zones, warm, fl, timings,
                                      screen, freeze)
            raced.append((loss, label, q, mirrored, rep, energy, fl))
        raced.sort(key=lambda t: t[0])
        kept = _kept_starts(raced, icfg.keep)
    else:
        label, q, mirrored = starts[0]
        kept = [(float("inf"), label, {k: v.detach().clone() for k, v in q.items()}, mirrored, None, None, [])]
    finals: list = []
    lowest = [float("inf")]   # the lowest weighed first-stage choice energy of the kept starts so far
    parked: list = []     # starts left behind by ``init.prune_ratio``: (label, q, mirrored, records, flags, stages)
    pruned: list = []     # what ``diagnostics`` says about them

    def finish(label, q, mirrored, records, fl, rest, stop=None) -> None:
        with labels(ctx, mirrored):
            ran = _schedule(ctx, model, cfg, rest, q, zones, warm, timings, records, fl, freeze, stop=stop)
        if ran < len(rest):
            parked.append((label, q, mirrored, records, fl, rest[ran:]))
            return
        finals.append(_Finished(_choice(records), label, q, mirrored, records, fl,
                                check_body(model, q, cfg.plausibility), _support_reasons(ctx, model, q, cfg),
                                limbs=tuple(ctx.limb_swaps)))

    def behind(label, mirrored):
        """``stop`` of a start's schedule: it stops after the first stage when its choice energy
        there (weighed like ``_Finished.weighed``) is over ``init.prune_ratio`` times the lowest of
        the starts before it. The whole first stage ranks the starts as the end does; a later
        stage's energy can rank them otherwise (docs/method.md, section D)."""
        def stop(record) -> bool:
            choice, best = _weighed(record["choice"], mirrored, icfg.mirror_energy_ratio), lowest[0]
            if np.isfinite(best) and best > 0 and choice > icfg.prune_ratio * best:
                pruned.append({"start": label, "after": record["name"], "ratio": round(choice / best, 2)})
                return True
            lowest[0] = min(best, choice)
            return False
        return stop

    for _race_loss, label, q, mirrored, rep, energy, fl in kept:
        records: list = []
        if rep is not None and screen == 0:   # the race ran the whole first stage
            records.append(_stage_record(name0, rep, energy))
            rest = stage_list[1:]
        else:
            rest = stage_list
        prune = icfg.prune_ratio > 0 and rest is stage_list
        finish(label, q, mirrored, records, fl, rest, behind(label, mirrored) if prune else None)
    if parked and not any(f.plausible for f in finals):
        # the pruning judged on energy alone: with no plausible body finished, the others finish too
        for label, q, mirrored, records, fl, rest in parked:
            finish(label, q, mirrored, records, fl, rest)
        pruned.clear()
    plausible = [f for f in finals if f.plausible]
    pool = plausible if plausible else finals
    # detected labels are the rule, mirrored ones the exception: their energy is weighed up
    best = min(pool, key=lambda f: f.weighed(icfg.mirror_energy_ratio))
    limb_diag: list = []
    limb_refits: dict = {}
    if not warm and icfg.limb_labels and ctx.keypoints_detected is not None:
        # a pair the detector swapped alone (keypoint_labels.py). When the mirrored labels won,
        # every pair is tried exchanged on the best body with the labels as detected, weighed like
        # the mirrored body (detectors are mostly right); then, when the chosen body holds a pair
        # crossed over its midline, that pair is tried exchanged on it, weighed as its labels are
        # (a body crossed so is less likely than a detector's swap)
        if best.mirrored:
            detected = [f for f in plausible if not f.mirrored]
            if detected:
                best = _try_exchanged(ctx, model, cfg, best, min(detected, key=lambda f: f.choice), tuple(LIMBS),
                                      True, "mirrored won", finals, limb_diag, zones, timings, freeze)
        crossed = _crossed_pairs(model, best.params, icfg.crossed_limb_ratio) if not best.limbs else ()
        if crossed:
            best = _try_exchanged(ctx, model, cfg, best, best, crossed, False, "crossed", finals, limb_diag,
                                  zones, timings, freeze)
    if not warm and icfg.refit_limb_px > 0 and ctx.keypoints is not None:
        refitted, limb_refits = _refit_stray_limbs(ctx, model, cfg, best, zones, timings, freeze)
        if refitted is not best:
            finals.append(refitted)
            best = refitted
    chosen, label, mirrored, records, fl = best.params, best.label, best.mirrored, best.records, best.flags
    reasons = best.out_of_range + best.unsupported
    ctx.limb_swaps = best.limbs
    set_labels(ctx, mirrored)   # the rest of the fit reads the chosen start's labels
    for f in fl:
        _add(flags, f)
    if best.out_of_range:
        _add(flags, "implausible")
    if best.unsupported:
        _add(flags, "unsupported")
    stages_run.extend(records)
    diagnostics["hypotheses"] = {
        "raced": [{"start": r[1], "loss": r[0]} for r in raced],
        "finished": [{"start": f.label, "loss": _choice(f.records, whole=True), "choice": f.choice,
                      "implausible": f.out_of_range + f.unsupported, "mirrored": bool(f.mirrored),
                      "stage_choices": {r["name"]: r["choice"] for r in f.records}} for f in finals],
        "chosen": label}
    if pruned:
        diagnostics["hypotheses"]["pruned"] = pruned
    if limb_diag:
        diagnostics["hypotheses"]["limb_labels"] = limb_diag
    if limb_refits:
        diagnostics["hypotheses"]["limb_refits"] = limb_refits
    if reasons:
        diagnostics["plausibility"] = reasons
    return chosen


def _exchange_limbs(ctx, model, cfg: MethodConfig, start, limbs, weigh: bool, full: bool, zones, timings,
                    freeze: tuple) -> list:
    """Refit the body ``start`` (``_Finished``) once per limb pair of ``limbs`` (``LIMBS`` names)
    with that pair exchanged on top of its labels (a detector swapped that pair alone).

    Fitted to the other side's keypoints, the pair may lie crossed over the body, which a warm
    schedule does not undo. Without ``full`` two starts, the body as it is and the pair at rest,
    race ``init.screen_iter`` iterations of the warm schedule's first stage and the lower runs
    the warm schedule; with it (a body known to hold the pair crossed) the warm schedule runs
    from each start of ``_pair_starts`` but the body as it is, and the lowest is kept (a few
    iterations pick the wrong one: a raised knee is reached from the seated start, whose race
    loss is the highest). Returns those ``_Finished`` (their records after the start's; with
    ``weigh`` weighed like mirrored ones); ``ctx``'s labels end as they were."""
    stage_list = cfg.stage_list(True)
    if start is None or not stage_list:
        return []
    mirrored, swaps = ctx.labels_mirrored, ctx.limb_swaps
    out = []
    try:
        for limb in limbs:
            ctx.limb_swaps = tuple(start.limbs) + (limb,)
            if full:
                runs = [(how, q, list(start.flags)) for how, q in _pair_starts(model, start.params, limb)[1:]]
            else:
                raced = []
                for how, q in _pair_starts(model, start.params, limb)[:2]:
                    fl = list(start.flags)
                    loss, _rep, _energy = _race(ctx, model, cfg, stage_list[0], q, start.mirrored, zones, True, fl,
                                                timings, cfg.init.screen_iter, freeze)
                    raced.append((loss, how, q, fl))
                runs = [min(raced, key=lambda r: r[0])[1:]]
            tried = []   # (choice, how, params, flags, records)
            for how, q, fl in runs:
                records: list = []
                with labels(ctx, start.mirrored):
                    _schedule(ctx, model, cfg, stage_list, q, zones, True, timings, records, fl, freeze)
                tried.append((_choice(records), how, q, fl, records))
            choice, how, q, fl, records = min(tried, key=lambda r: r[0])
            label = f"{start.label}, exchanged {limb}" + ("" if how == "as is" else f" {how}")
            out.append(_Finished(choice, label, q, start.mirrored, start.records + records, fl,
                                 check_body(model, q, cfg.plausibility), _support_reasons(ctx, model, q, cfg),
                                 limbs=tuple(ctx.limb_swaps), exchanged=weigh, from_rest=how != "as is"))
    finally:
        ctx.limb_swaps = swaps
        set_labels(ctx, mirrored)
    return out


def _try_exchanged(ctx, model, cfg: MethodConfig, best, start, limbs: tuple, weigh: bool, why: str, finals: list,
                   diag: list, zones, timings, freeze: tuple):
    """``_exchange_limbs`` of ``start`` for ``limbs``; returns the lowest weighed plausible body of
    ``best`` and those refits. ``weigh``: after the mirrored labels won, the refits are weighed
    like mirrored ones and two starts race; otherwise (a crossed body) they are weighed as
    ``start``'s labels and every start runs in full. The refits join ``finals``; ``diag`` gains
    what was tried."""
    exchanged = _exchange_limbs(ctx, model, cfg, start, limbs, weigh, not weigh, zones, timings, freeze)
    if not exchanged:
        return best
    finals += exchanged
    ratio = cfg.init.mirror_energy_ratio
    chosen = min([best] + [f for f in exchanged if f.plausible], key=lambda f: f.weighed(ratio))
    diag.append({"why": why, "start": start.label, "before": best.choice,
                 "from_rest": [f.limbs[-1] for f in exchanged if f.from_rest],
                 "tried": {f.limbs[-1]: f.choice for f in exchanged},
                 "chosen": f"{chosen.limbs[-1]} exchanged" if any(chosen is f for f in exchanged) else "kept"})
    return chosen


def _limb_starts(model, params: dict, limb: str, joints: tuple, sides: tuple) -> list[tuple[str, dict]]:
    """The starts of ``_REFIT_STARTS[limb]`` on the body ``params``: [(name, params)], each with
    the ``joints`` of ``sides`` at rest (``_limb_at_rest``) and that start's rotations on them."""
    names = model.body_joint_names
    out = []
    for name, start in _REFIT_STARTS[limb].items():
        q = {k: v.detach().clone() for k, v in params.items()}
        _limb_at_rest(model, q, joints, sides)
        pose = q["body_pose"].view(q["body_pose"].shape[0], -1, 3)
        for part, aa in start.items():
            for side in sides:
                if f"{side}_{part}" in names:
                    pose[:, names.index(f"{side}_{part}")] = torch.tensor(aa)
        out.append((name, q))
    return out


def _pair_starts(model, params: dict, limb: str) -> list[tuple[str, dict]]:
    """Starts for refitting a limb pair of the body ``params`` to other labels: [(how, params)]:
    the body as it is, the pair's joints (``_LIMB_JOINTS``) at rest, and at rest with each other
    start of ``_REFIT_STARTS`` on both sides (the legs seated; the arms forward, back)."""
    starts = _limb_starts(model, params, limb, _LIMB_JOINTS[limb], ("left", "right"))
    return [("as is", {k: v.detach().clone() for k, v in params.items()})] + [
        ("from rest" if name == "rest" else f"from rest, {name}", q) for name, q in starts]


# The body joints that move a limb pair of ``LIMBS``, by name in the body model; a stray limb's
# refit rests the collar too (the collar as fitted can hold the arm where it was).
_LIMB_JOINTS = {"arms": ("shoulder", "elbow", "wrist"), "legs": ("hip", "knee", "ankle", "foot")}
_REFIT_JOINTS = {"arms": ("collar",) + _LIMB_JOINTS["arms"], "legs": _LIMB_JOINTS["legs"]}
# The starts of a stray limb's refit, and of a crossed pair's (``_pair_starts``), by name:
# body_pose rotations of the side's joints on top of rest (canonical axes as
# ``init.LEG_TEMPLATES``: -x brings a thigh or an upper arm forward): rest and the arm forward or
# back; rest and seated legs. Each runs the whole warm schedule: a few iterations do not tell
# them apart.
_REFIT_STARTS = {"arms": {"rest": {}, "forward": {"shoulder": (-1.2, 0.0, 0.0)}, "back": {"shoulder": (0.8, 0.0, 0.0)}},
                 "legs": {"rest": {}, "seated": {"hip": (-1.5, 0.0, 0.0), "knee": (1.5, 0.0, 0.0)}}}
# The BODY_25 keypoints at the far end of each limb (the elbow, wrist / knee, ankle).
_LIMB_ENDS = {"arms": ("elbow", "wrist"), "legs": ("knee", "ankle")}


def _crossed_pairs(model, params: dict, ratio: float) -> tuple[str, ...]:
    """``keypoint_labels.crossed_limbs`` of the body ``params`` (none when ``ratio`` is 0)."""
    if ratio <= 0:
        return ()
    with torch.no_grad():
        return crossed_limbs(model(**params).body25[0].numpy(), ratio)


def _limb_at_rest(model, params: dict, parts: tuple, sides: tuple = ("left", "right")) -> None:
    """Set the joints ``parts`` (``_LIMB_JOINTS[limb]``, ...) of ``sides`` in
    ``params['body_pose']`` (1, 3 J) to the rest pose, in place: fitted to the pair's other labels,
    a limb may lie crossed over the body, and a warm schedule does not uncross it."""
    names = model.body_joint_names
    idx = [i for i, n in enumerate(names) if any(n == f"{s}_{p}" for s in sides for p in parts)]
    pose = params["body_pose"].view(params["body_pose"].shape[0], -1, 3)
    pose[:, idx] = 0.0


def _stray_limbs(ctx, model, params: dict, cfg: MethodConfig) -> list[tuple[str, str, float]]:
    """The limbs of the body ``params`` that miss their confident (``init.kabsch_min_conf``) end
    keypoints (``_LIMB_ENDS``, labelled as ``ctx`` holds them) by more than ``init.refit_limb_px``:
    [(side, limb, the larger miss in pixels)], the largest miss first."""
    with torch.no_grad():
        px = ctx.camera.project(model(**params).body25[0])
    kp = ctx.keypoints
    out = []
    for limb, ends in _LIMB_ENDS.items():
        for side in ("left", "right"):
            idx = [BODY25_NAMES.index(f"{side}_{e}") for e in ends]
            miss = [float((px[i] - kp[i, :2]).norm()) for i in idx if float(kp[i, 2]) >= cfg.init.kabsch_min_conf]
            if miss and max(miss) > cfg.init.refit_limb_px:
                out.append((side, limb, max(miss)))
    return sorted(out, key=lambda t: -t[2])


def _refit_stray_limbs(ctx, model, cfg: MethodConfig, best, zones, timings, freeze: tuple):
    """A cold frame's chosen body ``best`` (``_Finished``) whose arm or leg misses its confident
    end keypoints (``_stray_limbs``, ``init.refit_limb_px``): the search left that limb in a wrong
    minimum (a wrist a few tenths of a metre off while the rest of the body is on its keypoints),
    and the energy prefers the limb where its keypoints are.
    Each such limb in turn, the largest miss first, is set to rest on the body kept so far, then
    to each start of ``_REFIT_STARTS`` (rest, the limb forward, ...), and the warm schedule runs
    from each; the lowest is kept when its choice energy is below the body's and it is as
    plausible. Returns (the body kept, {limb: what happened}; {} when no limb missed)."""
    stage_list = cfg.stage_list(True)
    mirrored, swaps = ctx.labels_mirrored, ctx.limb_swaps
    ctx.limb_swaps = best.limbs
    set_labels(ctx, best.mirrored)
    try:
        stray = _stray_limbs(ctx, model, best.params, cfg) if stage_list else []
        diag: dict = {}
        for side, limb, miss in stray:
            tried = []   # (choice, params, flags, records) from each start
            for _name, q in _limb_starts(model, best.params, limb, _REFIT_JOINTS[limb], (side,)):
                fl = list(best.flags)
                records: list = []
                _schedule(ctx, model, cfg, stage_list, q, zones, True, timings, records, fl, freeze)
                tried.append((_choice(records), q, fl, records))
            choice, q, fl, records = min(tried, key=lambda r: r[0])
            name = f"{side}_{limb[:-1]}"
            refit = best._replace(choice=choice, label=f"{best.label}, {name} refitted", params=q,
                                  records=best.records + records, flags=fl,
                                  out_of_range=check_body(model, q, cfg.plausibility),
                                  unsupported=_support_reasons(ctx, model, q, cfg))
            keep = refit.choice < best.choice and (refit.plausible or not best.plausible)
            diag[name] = {"miss_px": round(miss, 1), "before": best.choice, "refitted": refit.choice, "kept": keep,
                          "starts": [round(r[0], 1) for r in tried]}
            if keep:
                best = refit
        return best, diag
    finally:
        ctx.limb_swaps = swaps
        set_labels(ctx, mirrored)


def _race(ctx, model, cfg: MethodConfig, stage, params, mirrored: bool, zones, warm, flags, timings, iters: int,
          freeze: tuple):
    """``iters`` iterations of ``stage`` ((name, StageConfig); 0: the whole stage) on ``params`` (in
    place), fitted to the labels ``mirrored`` says; its cost counts under "race". Returns (its last
    loss, inf when none or not finite; the stage's report; its energy)."""
    name, st = stage
    with labels(ctx, mirrored):
        rep, energy, dt = _run_stage(ctx, model, cfg, name, st, params, zones, warm, flags, race_iter=iters,
                                     freeze=freeze)
    _record(timings, [], "race", rep, energy, dt, flags)
    loss = float(rep.losses[-1]) if rep.losses else float("inf")
    return (loss if np.isfinite(loss) else float("inf")), rep, energy


def _kept_starts(raced: list, keep: int) -> list:
    """The starts that run the whole schedule: the ``keep`` lowest of the race (``raced``: tuples
    sorted by loss, the labels' ``mirrored`` at index 3) fitted to the labels as detected, and
    the lowest fitted to them mirrored in a place of its own. A few iterations of the first
    stage tell a body from its mirrored twin poorly (on the tuning sets a mirrored start of a
    front view often raced best, and in a shared place it pushed out the detected start that
    would have won), so the whole energy decides between the labellings."""
    detected = [r for r in raced if not r[3]][:keep]
    mirrored = [r for r in raced if r[3]]
    return detected + mirrored[:1] if detected else mirrored[:keep]


def _fit_both_limb_labels(ctx, model, cfg: MethodConfig, stage_list, params, swaps: tuple, zones, flags,
                          timings, stages_run, diagnostics) -> dict:
    """A warm frame whose previous body matches the limb pairs ``swaps`` clearly better exchanged
    (``keypoint_labels.limbs_to_swap``): the warm schedule runs from ``params`` with the limbs as
    labelled and with them exchanged, and the lower choice energy (``_stage_record``) wins.
    Either frame may hold the detector's swap: exchanging on the previous body's word alone would
    hand a swap that a cold frame was fitted to on to every later frame. When the previous frame
    held the swap, its body lies with the pairs crossed for the labels as they are, so with
    ``warm_start.limb_from_rest`` the labels as they are also run from each start of
    ``_pair_starts`` but the body as it is (each doubted pair at rest, seated, ...), each in full
    like a crossed cold body's refits. ``ctx.limb_swaps`` ends as the winner's;
    ``diagnostics['limb_labels']`` says what happened."""
    tries = [((), "previous", params)]
    if cfg.warm_start.limb_from_rest:
        tries += [((), f"{limb} {how}", q) for limb in swaps for how, q in _pair_starts(model, params, limb)[1:]]
    tries.append((tuple(swaps), "previous", params))
    runs = []
    for limbs, how, start in tries:
        ctx.limb_swaps = limbs
        set_labels(ctx, ctx.labels_mirrored)
        fl: list = list(flags)
        records: list = []
        diag: dict = {}
        q = {k: v.detach().clone() for k, v in start.items()}
        q = _fit_hypotheses(ctx, model, cfg, stage_list, q, [], zones, True, fl, timings, records, diag)
        runs.append((_choice(records), limbs, q, fl, records, diag, how))
    best = min(runs, key=lambda r: r[0])
    _loss, limbs, chosen, fl, records, diag, how = best
    ctx.limb_swaps = limbs
    set_labels(ctx, ctx.labels_mirrored)
    flags[:] = fl
    stages_run.extend(records)
    diagnostics.update(diag)
    diagnostics["limb_labels"] = {"exchanged": list(swaps), "as_labelled": min(r[0] for r in runs if not r[1]),
                                  "as_labelled_starts": {r[6]: r[0] for r in runs if not r[1]},
                                  "limbs_exchanged": runs[-1][0],
                                  "chosen": "limbs exchanged" if limbs else "as labelled", "start": how}
    return chosen


def _support_reasons(ctx, model, params: dict, cfg: MethodConfig) -> list[str]:
    """``plausibility.check_support`` of the body ``params`` against the frame's scene."""
    sdf = getattr(ctx.prep, "sdf", None)
    if sdf is None:
        return []
    with torch.no_grad():
        verts = model(**params).vertices[0].numpy()
    return check_support(verts, ctx.prep.sdf_np, cfg.plausibility)


def _went_wrong(ctx, model, params, previous, rcfg) -> list[str]:
    """Why a warm-started fit looks wrong (empty: it does not): its confident keypoints are
    off by more than ``max_keypoint_px`` (the median, so a few bad detections do not count), or its joints moved more than
    ``max_jump`` metres on average from the previous fit (``previous``: its params)."""
    why = []
    with torch.no_grad():
        out = model(**params)
        if ctx.keypoints is not None:
            err = keypoint_error_px(ctx.camera.project(out.body25[0]), ctx.keypoints, reduce=torch.median)
            if np.isfinite(err) and err > rcfg.max_keypoint_px:
                why.append(f"keypoints {err:.0f} px off")
        prev = model(**previous)
        jump = (out.joints[0] - prev.joints[0]).norm(dim=-1).mean()
        if float(jump) > rcfg.max_jump:
            why.append(f"joints moved {float(jump):.2f} m")
    return why


def _recover(ctx, frame, model, cfg: MethodConfig, base, params, init, zones, flags, timings, stages_run,
             diagnostics) -> dict:
    """A warm-started fit that went wrong (``_went_wrong``) is fitted from a fresh start too,
    with the warm frame's frozen parameters (the shape) held at the previous fit's, so that the
    two choice energies (``_stage_record``) compare the pose alone; the lower wins. ``diagnostics['recovery']`` says
    what happened."""
    previous = _warm_params(init, base)
    if previous is None:   # not finite: the frame was not warm-started, nothing to recover
        return params
    why = _went_wrong(ctx, model, params, previous, cfg.recovery)
    if not why:
        return params
    t0 = time.perf_counter()
    warm_mirrored = ctx.labels_mirrored
    warm_loss = _choice(stages_run)
    held = tuple(n for n in cfg.warm_start.freeze if n in previous)
    base_held = {**base, **{n: previous[n].clone() for n in held}}
    cold, info = fit_init.initialise(ctx, frame, base_held, shape_free="betas" not in held)
    candidates = info.pop("candidates", [])
    cold_runs: list = []
    cold_diag: dict = {}
    cold_flags: list = []
    cold = _fit_hypotheses(ctx, model, cfg, cfg.stage_list(False), cold, candidates, zones, False, cold_flags,
                           timings, cold_runs, cold_diag, freeze=held)
    cold_loss = _choice(cold_runs)
    timings["stages"]["recovery"] = time.perf_counter() - t0
    took = bool(np.isfinite(cold_loss) and cold_loss < warm_loss)
    diagnostics["recovery"] = {"why": why, "warm_loss": float(warm_loss), "cold_loss": float(cold_loss),
                               "recovered": took}
    if not took:
        set_labels(ctx, warm_mirrored)
        return params
    stages_run[:] = [s for s in stages_run if s["name"] == "init"] + cold_runs
    _add(flags, "recovered")
    for f in ("implausible", "unsupported"):
        if f in flags and f not in cold_flags:
            flags.remove(f)
    for f in cold_flags:
        _add(flags, f)
    diagnostics["hypotheses"] = cold_diag.get("hypotheses")
    if "plausibility" in cold_diag:
        diagnostics["plausibility"] = cold_diag["plausibility"]
    else:
        diagnostics.pop("plausibility", None)
    return cold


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


def _warm_params(init: dict, base: dict) -> dict | None:
    """The parameters of a previous fit ``init`` (name -> array-like) as (1, n) float32 torch
    tensors to warm-start from, those it lacks taken from ``base``; None when any is not finite."""
    params = {k: torch.as_tensor(v, dtype=torch.float32).detach().clone().reshape(1, -1)
              for k, v in init.items() if k in base}
    for k in base:
        params.setdefault(k, base[k])
    return params if all(torch.isfinite(v).all() for v in params.values()) else None


def _person_of_previous_fit(frame, prep, model, init: dict | None):
    """(frame, switched): ``frame`` as it is, or, when the mask could not tell its people apart
    (``frame.other_poses``, flag ``ambiguous_person``: the reader's pick fell to confidence) and
    the fit is warm-started from ``init``, the frame with the keypoints of the person the
    previous body matches best (projected; each person as detected or mirrored, its keypoints
    above 0.1 confidence): a confident person off the body (a poster, a reflection) would
    otherwise take a hidden person's fit away. The hands, face and gender read with the first
    pick are dropped when it switches: they are that person's."""
    import dataclasses

    if init is None or not frame.other_poses or frame.keypoints is None:
        return frame, False
    params = _warm_params(init, model.zero_params(1))
    if params is None:
        return frame, False
    with torch.no_grad():
        px = prep.camera.project(model(**params).body25[0])
    poses = [np.asarray(frame.keypoints, np.float32)] + [np.asarray(p, np.float32) for p in frame.other_poses]

    def error(pose) -> float:
        t = torch.as_tensor(pose)
        return min(keypoint_error_px(px, t, min_conf=0.1), keypoint_error_px(px, mirror_keypoints(t), min_conf=0.1))

    errors = [error(p) for p in poses]
    best = int(np.argmin(errors))
    if best == 0 or not np.isfinite(errors[best]):
        return frame, False
    others = [p for i, p in enumerate(poses) if i != best]
    return dataclasses.replace(frame, keypoints=poses[best], other_poses=others, hand_left=None, hand_right=None,
                               face=None, gender=None), True


def _fit_frame(frame, scene_prep, model, config: MethodConfig, init, freezone_provider, next_frame, zone):
    t_start = time.perf_counter()
    cfg = config
    rng = np.random.default_rng(cfg.seed)
    frame, switched = (_person_of_previous_fit(frame, scene_prep, model, init) if cfg.warm_start.previous_person
                       else (frame, False))
    flags = [f for f in list(frame.flags) + list(scene_prep.flags)]
    if switched:
        _add(flags, "other_person")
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
    stages_run: list = []
    diagnostics: dict = {}
    next_zone, zones = None, None
    if ctx.keypoints is None and ctx.scan_index is None:
        _add(flags, "failed")
        params, status = base, "failed"
        with torch.no_grad():
            params = fit_init._init_params(model, np.eye(3), np.zeros(3), base)
    else:
        status = "ok"
        t0 = time.perf_counter()
        params = _warm_params(init, base) if init is not None else None
        if params is not None:
            timings["warm_start"] = True
        if params is None:
            params, info = fit_init.initialise(ctx, frame, base)
            timings["stages"]["init"] = time.perf_counter() - t0
            stages_run.append({"name": "init", **{k: v for k, v in info.items() if k != "target"}})
        warm = init is not None and "warm_start" in timings
        limb_doubt: tuple = ()
        wcfg = cfg.warm_start
        if warm and ctx.keypoints_detected is not None and (wcfg.mirror_ratio > 0 or wcfg.limb_ratio > 0):
            # a warm frame takes the labels that agree with the previous fit, and doubts the limb
            # pairs that agree with it exchanged (keypoint_labels.py)
            with torch.no_grad():
                previous_px = ctx.camera.project(model(**params).body25[0])
            if wcfg.mirror_ratio > 0 and previous_body_prefers_mirrored(previous_px, ctx.keypoints_detected,
                                                                        wcfg.mirror_ratio):
                set_labels(ctx, True)
            if wcfg.limb_ratio > 0 and ctx.keypoints is not None:
                limb_doubt = limbs_to_swap(previous_px, ctx.keypoints, wcfg.limb_ratio)
        stage_list = cfg.stage_list(warm)
        uses_zone = any(_weights_fz(st) for st in cfg.stages.values())
        provider = freezone_provider or (make_provider(cfg.freezone) if uses_zone else None)
        zones = ZoneSchedule(provider, cfg.freezone, frame, scene_prep, timings, handed=zone, enabled=uses_zone)
        if warm and any(_weights_fz(st) for _, st in stage_list):
            with torch.no_grad():
                start = model(**params)
            zones.start_first(start.joints[0, 0].numpy(), start.vertices[0])
        candidates = stages_run[-1].pop("candidates", []) if stages_run and stages_run[-1]["name"] == "init" else []
        try:
            if limb_doubt:
                params = _fit_both_limb_labels(ctx, model, cfg, stage_list, params, limb_doubt, zones, flags,
                                               timings, stages_run, diagnostics)
            else:
                params = _fit_hypotheses(ctx, model, cfg, stage_list, params, candidates, zones, warm, flags,
                                         timings, stages_run, diagnostics)
            if warm and cfg.recovery.use and stage_list:
                params = _recover(ctx, frame, model, cfg, base, params, init, zones, flags, timings,
                                  stages_run, diagnostics)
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
            result.metrics = _metrics(scene_prep, ctx.scan_clean, result.vertices, result.internal_points)
            if getattr(scene_prep, "sdf", None) is not None:
                gap, sink = support_distances(result.vertices, scene_prep.sdf_np)
                diagnostics["support"] = {"gap_m": round(gap, 4), "sink_m": round(sink, 4)}
    if ctx.labels_mirrored:
        _add(flags, "keypoints_mirrored")
    if ctx.limb_swaps:
        _add(flags, "limbs_swapped")
    timings["total"] = time.perf_counter() - t_start
    result.timings = timings
    result.diagnostics = {"scan_clean": ctx.scan_report, **diagnostics}
    return result, next_zone
