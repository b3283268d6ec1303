"""The starts of a cold frame: orientations, placements and leg templates (docs/method.md,
section D: initialisation and hypotheses).

Headings: the body upright (canonical +y -> world up) facing the camera horizontally, or lying
on its back, turned about the vertical by a coarse sweep (one forward pass each, scored on the
2D torso and face keypoints); the best of the sweep and that start turned 180 degrees (2D cannot
tell a body from its mirror turned about the vertical); and, when the frame has a scan, the
best of a second sweep fitted to the keypoints with left and right exchanged
(``keypoint_labels.py``: detectors mirror back views). Placement: the root at the depth target
(the TSV mean for ours, the scan mean for PROX-D / SMPLify-D, or, without a scan, a point on the
ray through the 2D torso at a depth guessed from the shoulder width), or, from the Kabsch start,
where the rigid fit of the torso joints to the torso keypoints lifted onto the depth puts it.
Leg templates: straight and seated. Each start's orientation and translation are fitted to the
2D shoulders and hips with a prior pulling the root's camera depth to its target; the fitting
code races them (``fitting.py``).
"""
from __future__ import annotations

import numpy as np
import torch

from ..body.rotations import matrix_to_axis_angle
from . import terms as T
from .keypoint_labels import labels
from .optimizer import run_stage

SHOULDERS = (2, 5)
HIPS = (9, 12)
TORSO = SHOULDERS + HIPS
FACE = (0, 15, 16, 17, 18)  # nose, eyes, ears: in front of / beside the head, they tell the facing
SHOULDER_WIDTH_M = 0.35


def facing_rotation(forward_world, up_world) -> np.ndarray:
    """(3, 3) rotation canonical -> world with canonical +y on ``up_world`` and +z on the
    horizontal part of ``forward_world`` (columns: body left, up, forward)."""
    up = np.asarray(up_world, np.float64)
    up = up / np.linalg.norm(up)
    f = np.asarray(forward_world, np.float64)
    f = f - up * (f @ up)
    if np.linalg.norm(f) < 1e-9:
        f = np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.cross(up, [0.0, 1.0, 0.0])
    f = f / np.linalg.norm(f)
    left = np.cross(up, f)
    return np.stack([left, up, f], axis=1)


def turn_about(R: np.ndarray, up_world, angle: float = np.pi) -> np.ndarray:
    """R rotated by ``angle`` about the world up axis."""
    from scipy.spatial.transform import Rotation

    up = np.asarray(up_world, np.float64)
    return Rotation.from_rotvec(up / np.linalg.norm(up) * angle).as_matrix() @ R


def posture_rotation(R_upright: np.ndarray, up_world, posture: str) -> np.ndarray:
    """The upright, camera-facing start ``R_upright`` turned into a posture: 'upright' (as is),
    'supine' (lying on the back: body up horizontal, away from the camera, face to the ceiling),
    'prone' (lying face down), 'left_side' / 'right_side' (lying on that side: the supine body
    rolled a quarter turn about its length; the heading sweep turns it about the vertical)."""
    if posture == "upright":
        return R_upright
    from scipy.spatial.transform import Rotation

    left = R_upright[:, 0]
    angle = {"supine": -np.pi / 2, "prone": np.pi / 2, "left_side": -np.pi / 2, "right_side": -np.pi / 2}.get(posture)
    if angle is None:
        from ..errors import ParameterError

        raise ParameterError(f"init.postures: unknown posture '{posture}' (upright, supine, prone, left_side, "
                             "right_side)")
    R = Rotation.from_rotvec(left * angle).as_matrix() @ R_upright
    if posture in ("left_side", "right_side"):
        # roll about the body's own length (its up axis, now horizontal): the left side down is a
        # roll that lowers the left axis
        length = R[:, 1]
        roll = np.pi / 2 if posture == "left_side" else -np.pi / 2
        R = Rotation.from_rotvec(length * roll).as_matrix() @ R
    return R


def depth_target(ctx, frame, kind: str) -> np.ndarray:
    """(3,) world frame: the TSV mean / scan mean, or a guess from the 2D torso without a scan."""
    if kind == "tsv" and ctx.tsv is not None and len(ctx.tsv):
        return ctx.tsv.numpy().astype(np.float64).mean(0)
    if len(ctx.scan):
        return ctx.scan.numpy().astype(np.float64).mean(0)
    cam = ctx.camera
    kp = ctx.keypoints.numpy() if ctx.keypoints is not None else None
    z = 2.5
    uv = np.array([cam.cx, cam.cy])
    if kp is not None:
        ok = [i for i in TORSO if kp[i, 2] > 0]
        if ok:
            uv = kp[ok, :2].mean(0)
        if kp[SHOULDERS[0], 2] > 0 and kp[SHOULDERS[1], 2] > 0:
            w = np.linalg.norm(kp[SHOULDERS[0], :2] - kp[SHOULDERS[1], :2])
            if w > 10:
                z = float(np.clip(cam.fx * SHOULDER_WIDTH_M / w, 0.5, 8.0))
    p_cam = np.array([(uv[0] - cam.cx) / cam.fx * z, (uv[1] - cam.cy) / cam.fy * z, z])
    return cam.to_world_np(p_cam[None])[0]


_ROOT_CACHE: dict = {}


def _init_params(model, R: np.ndarray, target: np.ndarray, base: dict) -> dict:
    """Params with orientation ``R`` and the root (rotation centre, so independent of R) at
    ``target``."""
    p = {k: v.detach().clone() for k, v in base.items()}
    p["global_orient"] = matrix_to_axis_angle(torch.as_tensor(R, dtype=torch.float32))[None].clone()
    key = (id(model), tuple(p["betas"].reshape(-1).tolist()), tuple(p["body_pose"].reshape(-1).tolist()))
    if key not in _ROOT_CACHE:
        with torch.no_grad():
            _ROOT_CACHE.clear() if len(_ROOT_CACHE) > 64 else None
            # with the identity orientation, not ``R``: the root does not depend on it, but its
            # float rounding does, and the cache must not keep the first caller's rounding
            # (that made a fit depend on which frame the process fitted first)
            zero = {**p, "transl": torch.zeros(1, 3), "global_orient": torch.zeros_like(p["global_orient"])}
            _ROOT_CACHE[key] = model(**zero).joints[0, 0].numpy()
    root = _ROOT_CACHE[key]
    p["transl"] = torch.as_tensor(target - root, dtype=torch.float32)[None].clone()
    return p


def _torso_loss(ctx, p, target, icfg, joints=TORSO, centred: bool = False):
    """loss_fn() of the init stage: 2D ``joints`` (default shoulders + hips) and the depth prior,
    for params ``p``; ``centred``: for the body moved by ``_torso_shift`` (as the sweep scores
    its entries), from the same forward pass, and with ``init.sweep_scaled`` first scaled to the
    detected torso's size (``_scaled_to_torso``)."""
    model, cam = ctx.model, ctx.camera
    w = icfg.weights
    kpw = torch.zeros(25)
    kpw[list(joints)] = 1.0
    tgt = torch.as_tensor(target, dtype=torch.float32)
    sigma = ctx.cfg.terms.kp_sigma

    def loss_fn():
        out = model(**p)
        body25, root = out.body25[0], out.joints[0, 0]
        if centred:
            body25, root = _scaled_to_torso(ctx, body25, root, joints, _sweep_scale_range(ctx, icfg))
            shift = _torso_shift(ctx, body25.detach())
            body25, root = body25 + shift, root + shift
        kp = T.keypoints_2d(cam.project(body25), ctx.keypoints, kpw, sigma) * (25.0 / len(joints))
        return w.keypoints * kp + w.depth_prior * T.depth_prior(root, tgt, cam)

    return loss_fn


def torso_fixes_orientation(keypoints) -> bool:
    """Whether the 2D torso of ``keypoints`` ((25, 3) tensor, confidence 0: missing) fixes a
    body's orientation: both shoulders and a hip. Two shoulders alone (a person behind a desk,
    a table or the back of a sofa) leave the tilt about the shoulder line free."""
    conf = keypoints[:, 2].detach().cpu().numpy()
    return bool(all(conf[i] > 0 for i in SHOULDERS) and any(conf[i] > 0 for i in HIPS))


def _fit_orient(ctx, p, target, icfg, ocfg, fit_rotation: bool = True):
    """Fit global_orient + transl to the 2D torso + depth prior; returns (params, loss, report).
    fit_rotation False (a torso without a hip, ``initialise``): only transl is fitted, the start
    keeps its posture and heading."""
    loss_fn = _torso_loss(ctx, p, target, icfg)
    free = [p["global_orient"], p["transl"]] if fit_rotation else [p["transl"]]
    rep = run_stage(free, loss_fn, max_outer=1,
                    max_iter=icfg.max_iter, history=ocfg.history, lr=ocfg.lr, rel_tol=ocfg.rel_tol,
                    divergence_factor=ocfg.divergence_factor)
    for t in (p["global_orient"], p["transl"]):
        t.requires_grad_(False)
    return p, rep.losses[-1], rep


# Leg templates of the starts (body_pose rotations, radians, canonical axes: +x on a knee flexes
# it, -x on a hip brings the thigh forward): straight (standing or lying) and seated.
LEG_TEMPLATES = {
    "straight": {},
    "seated": {"left_hip": (-1.5, 0.0, 0.0), "right_hip": (-1.5, 0.0, 0.0),
               "left_knee": (1.5, 0.0, 0.0), "right_knee": (1.5, 0.0, 0.0)},
}


def with_legs(model, base: dict, legs: str) -> dict:
    """``base`` (dict of (1, n) tensors) with the leg template ``legs`` in its body_pose."""
    template = LEG_TEMPLATES.get(legs)
    if template is None:
        from ..errors import ParameterError

        raise ParameterError(f"init.legs: unknown leg template '{legs}' ({', '.join(LEG_TEMPLATES)})")
    p = {k: v.detach().clone() for k, v in base.items()}
    names = list(model.body_joint_names)
    for joint, aa in template.items():
        if joint in names:
            i = names.index(joint)
            p["body_pose"][0, 3 * i:3 * i + 3] = torch.tensor(aa)
    return p


def lift_keypoints(ctx, joints, min_conf: float, radius_px: float, min_points: int = 5,
                   behind: float = 0.0) -> dict:
    """Keypoints lifted onto the depth: {BODY_25 index: (3,) world point} for the confident
    ``joints`` with at least ``min_points`` cleaned scan points within ``radius_px`` of them in
    the image, at their median camera depth plus ``behind`` metres (a joint lies behind the skin)."""
    scan = ctx.scan_clean
    if ctx.keypoints is None or scan is None or len(scan) < min_points:
        return {}
    cam = ctx.camera
    pc = cam.to_cam_np(scan)
    uv, z = cam.project_cam_np(pc)
    kp = ctx.keypoints.numpy()
    out = {}
    for j in joints:
        if kp[j, 2] < min_conf:
            continue
        near = np.linalg.norm(uv - kp[j, :2], axis=1) < radius_px
        if near.sum() < min_points:
            continue
        zj = float(np.median(z[near])) + behind
        p_cam = np.array([(kp[j, 0] - cam.cx) / cam.fx * zj, (kp[j, 1] - cam.cy) / cam.fy * zj, zj])
        out[j] = cam.to_world_np(p_cam[None])[0]
    return out


def kabsch_start(ctx, base: dict, icfg) -> tuple[np.ndarray, np.ndarray] | None:
    """(R (3, 3) canonical -> world, root (3,) world) of the rigid fit of the body's torso
    joints to the torso keypoints lifted onto the depth, or None when fewer than three (with a
    shoulder and a hip) can be lifted."""
    from ..geometry.procrustes import rigid_procrustes

    lifted = lift_keypoints(ctx, TORSO, icfg.kabsch_min_conf, icfg.kabsch_radius_px, behind=icfg.kabsch_behind)
    if len(lifted) < 3 or not any(j in lifted for j in SHOULDERS) or not any(j in lifted for j in HIPS):
        return None
    idx = sorted(lifted)
    with torch.no_grad():
        rest = ctx.model(**{**base, "global_orient": torch.zeros(1, 3), "transl": torch.zeros(1, 3)})
    X = rest.body25[0, idx].numpy().astype(np.float64)
    R, t = rigid_procrustes(X, np.stack([lifted[j] for j in idx]))
    root = R @ rest.joints[0, 0].numpy().astype(np.float64) + t
    return R, root


def initialise(ctx, frame, base: dict, shape_free: bool = True) -> tuple[dict, dict]:
    """Initial parameters (dict of (1, n) tensors) and an info dict (target, starts, reports).

    info['candidates']: the fitted starts [(label, params, mirrored)], best torso + face loss
    first: every leg template (``init.legs``) from the best heading of the sweep and, with the
    flip test, from that heading turned 180 degrees, from the rigid fit to the lifted torso
    keypoints (``init.kabsch``) and, with ``init.mirror_labels`` and a scan, from the best
    heading of the sweep with the labels mirrored (``mirrored``: the start's keypoints are the detected ones
    with left and right exchanged). The fit races them on its first stage (``fitting.py``).
    With ``init.sized_start`` and ``shape_free`` (the caller does not hold the shape), when the
    scale of the sweep's best entry differs from 1 by ``init.sized_start_min`` or more, that
    heading also starts with the body of that size (``sized_betas``), and the race decides."""
    icfg, ocfg = ctx.cfg.init, ctx.cfg.optim
    up = np.asarray(icfg.world_up, np.float64)
    target = depth_target(ctx, frame, icfg.depth_target)
    R0 = facing_rotation(ctx.camera.center_world - target, up)
    info = {"target": target.tolist(), "flip_tested": False}
    p = _init_params(ctx.model, R0, target, base)
    if ctx.keypoints is None:
        info["fitted"] = False
        return p, info
    kp = ctx.keypoints.numpy()
    a, b = SHOULDERS
    close = bool(kp[a, 2] > 0 and kp[b, 2] > 0
                 and np.linalg.norm(kp[a, :2] - kp[b, :2]) < icfg.flip_threshold_px)
    # the labels as the context holds them and, with ``init.mirror_labels`` and a scan, left and
    # right exchanged (``keypoint_labels.py``; without depth nothing tells a body from its
    # mirrored twin turned 180 degrees): each gets its own sweep and (``init.mirror_kabsch``)
    # Kabsch start; the flip test only the labels as held (mirrored, it would repeat a start
    # turned 180 degrees with the same 2D layout and the same side towards the camera)
    held = ctx.labels_mirrored
    mirror = icfg.mirror_labels and ctx.keypoints_detected is not None and ctx.scan_index is not None
    label_sets = [held, not held] if mirror else [held]
    # a torso without a hip leaves the tilt free: the starts' orientations are not fitted to it
    fit_rotation = not icfg.orient_needs_hip or torso_fixes_orientation(ctx.keypoints)
    headings: list[tuple] = []   # (R, yaw, root target, label, mirrored[, its own base: a shape of its own])
    for mirrored in label_sets:
        with labels(ctx, mirrored):
            R_start, yaw, sweep_best, per_posture = _best_heading(ctx, R0, up, target, base, icfg)
        tag = ", mirrored labels" if mirrored else ""
        if mirrored == held and sweep_best is not None:
            info["sweep_best"] = sweep_best
            scale = float(sweep_best.get("scale", 1.0))
            # sized_betas costs a dozen forward passes: only where a sized start may be added
            if icfg.sized_start and shape_free and abs(scale - 1.0) >= icfg.sized_start_min:
                betas = sized_betas(ctx.model, scale)
                if bool(betas.abs().max() > 0):
                    sized = {**base, "betas": betas.to(base["betas"].dtype)}
                    headings.append((R_start, yaw, target, "sweep sized" + tag, mirrored, sized))
                    info["start_scale"] = scale
        headings.append((R_start, yaw, target, "sweep" + tag, mirrored))
        if mirrored != held:
            # the rigid fit to the lifted torso as mirrored: in 2D it repeats the held labels' Kabsch
            # start turned 180 degrees, but the depth tells the two apart (front or back towards
            # the camera), and a side view's best sweep heading can be far from either
            if icfg.kabsch and icfg.mirror_kabsch:
                h = _kabsch_heading(ctx, base, icfg, mirrored, tag)
                if h is not None:
                    headings.append(h)
            continue
        # the flip test: the start turned 180 degrees about the vertical as well -- when the
        # shoulders are close (as in the reference), or always with ``init.always_flip`` (2D
        # cannot tell a body from its mirror turned about the vertical; the first stage decides)
        if close or icfg.always_flip:
            headings.append((turn_about(R_start, up, np.pi), yaw + 180.0, target, "sweep turned" + tag, mirrored))
        # a torso without hips fits a body lying on its back as well as an upright one: the best
        # heading of every other posture starts too, and the race decides (with the depth, given a scan)
        if not fit_rotation and sweep_best is not None:
            for posture, (R_p, yaw_p) in per_posture.items():
                if posture == sweep_best["posture"]:
                    continue
                headings.append((R_p, yaw_p, target, f"sweep {posture}" + tag, mirrored))
                headings.append((turn_about(R_p, up, np.pi), yaw_p + 180.0, target, f"sweep {posture} turned" + tag,
                                 mirrored))
        if icfg.kabsch:
            h = _kabsch_heading(ctx, base, icfg, mirrored, tag)
            if h is not None:
                headings.append(h)
                info["kabsch_root"] = h[2].tolist()
    tried, fitted = [], []
    seconds, evals = 0.0, 0
    for legs in icfg.legs:
        for Rs, y, tgt, how, mirrored, *own in headings:
            q = _init_params(ctx.model, Rs, tgt, with_legs(ctx.model, own[0] if own else base, legs))
            with labels(ctx, mirrored):
                q, _, rep_q = _fit_orient(ctx, q, tgt, icfg, ocfg, fit_rotation)
                with torch.no_grad():  # choose on torso + face: the face tells a side view's facing
                    loss_q = float(_torso_loss(ctx, q, tgt, icfg, TORSO + FACE)())
            seconds += rep_q.seconds
            evals += rep_q.evaluations
            label = f"{how}, {legs} legs"
            tried.append({"start": label, "yaw_deg": float(y), "loss": loss_q})
            fitted.append((loss_q, label, q, mirrored))
    fitted.sort(key=lambda t: t[0])
    loss, chosen, p, _ = fitted[0]
    info.update(fitted=True, loss=loss, evaluations=evals, seconds=seconds, flip_tested=close, starts=tried,
                chosen=chosen, flipped=bool("turned" in chosen))
    info["candidates"] = [(label, q, mirrored) for _, label, q, mirrored in fitted]
    return p, info


def _kabsch_heading(ctx, base: dict, icfg, mirrored: bool, tag: str) -> tuple | None:
    """The Kabsch start (``kabsch_start``) from the keypoints labelled ``mirrored``, as a heading
    of ``initialise``: (R (3, 3), yaw nan, root target (3,) world, label, mirrored); None when the
    torso cannot be lifted onto the scan."""
    with labels(ctx, mirrored):
        k = kabsch_start(ctx, base, icfg)
    return None if k is None else (k[0], float("nan"), k[1], "kabsch" + tag, mirrored)


def _best_heading(ctx, R0: np.ndarray, up: np.ndarray, target: np.ndarray, base: dict, icfg):
    """(R (3, 3), yaw degrees, summary dict or None, per posture) of the best start of the coarse
    sweep of postures x headings (one forward pass each, scored on the torso + face keypoints
    as ``ctx`` labels them); per posture: posture -> (R, yaw) of its best heading. ``R0``
    (facing the camera, upright) and no postures without a sweep."""
    step = icfg.yaw_sweep_deg
    postures = list(icfg.postures)
    if step <= 0 and len(postures) <= 1:
        return R0, 0.0, None, {}
    bests = {}
    for posture in postures:
        Rp = posture_rotation(R0, up, posture)
        sweep = []
        for y in (np.arange(0.0, 360.0, step) if step > 0 else [0.0]):
            Ry = turn_about(Rp, up, np.deg2rad(y))
            q = _init_params(ctx.model, Ry, target, base)
            with torch.no_grad():
                loss = _torso_loss(ctx, q, target, icfg, TORSO + FACE, centred=icfg.sweep_centred)()
            sweep.append((float(loss), float(y), Ry))
        bests[posture] = min(sweep, key=lambda t: t[0])
    posture = min(bests, key=lambda k: bests[k][0])   # the first posture on a tie, as a single sweep
    loss, yaw, R = bests[posture]
    best = {"posture": posture, "yaw_deg": yaw, "loss": loss, "scale": 1.0}
    scale_range = _sweep_scale_range(ctx, icfg)
    if icfg.sweep_centred and scale_range is not None:
        with torch.no_grad():
            out = ctx.model(**_init_params(ctx.model, R, target, base))
            best["scale"] = _torso_scale(ctx, out.body25[0], TORSO + FACE, scale_range)[0]
    return R, yaw, best, {k: (b[2], b[1]) for k, b in bests.items()}


def _torso_shift(ctx, body25_world: torch.Tensor) -> torch.Tensor:
    """(3,) float32 world shift, metres, across the camera's view at the body's depth, that
    centres the projected torso joints of ``body25_world`` ((25, 3) world frame) on the detected
    ones (``ctx.keypoints``, confident torso joints only); zeros when none is confident.
    Without it a sweep entry keeps its root on the depth target, and a posture is scored on
    where the target puts its torso rather than on its shape: with only the upper body seen (the
    scan mean near the chest), an upright body's shoulders land high above their keypoints and
    a body lying towards the camera wins the sweep."""
    kp = ctx.keypoints.numpy()
    ok = [j for j in TORSO if kp[j, 2] > 0]
    if not ok:
        return torch.zeros(3)
    cam = ctx.camera
    joints_cam = cam.to_cam_np(body25_world[ok].numpy())
    uv, z = cam.project_cam_np(joints_cam)
    depth = float(np.mean(z))
    if depth <= 0.1:
        return torch.zeros(3)
    du, dv = kp[ok, :2].mean(0) - uv.mean(0)
    centre = joints_cam.mean(0)
    moved = centre + np.array([du / cam.fx * depth, dv / cam.fy * depth, 0.0])
    shift = cam.to_world_np(moved[None])[0] - cam.to_world_np(centre[None])[0]
    return torch.as_tensor(shift, dtype=torch.float32)


def _sweep_scale_range(ctx, icfg) -> tuple | None:
    """``init.sweep_scale_range`` where the sweep scales its entries (``init.sweep_scaled``, and
    a scan: without one the depth target comes from the 2D shoulder width of a mean-sized body,
    so an entry's 2D size says nothing about the person's), else None."""
    if not icfg.sweep_scaled or ctx.scan_index is None:
        return None
    return tuple(icfg.sweep_scale_range)


def _torso_scale(ctx, body25_world: torch.Tensor, joints, scale_range) -> tuple[float, list]:
    """(factor, confident joints): the factor that gives the projected confident ``joints`` of
    ``body25_world`` ((25, 3) world frame) the detected ones' spread (root mean square about
    their mean, pixels), clipped to ``scale_range`` ((lo, hi)); 1 with fewer than two confident
    joints."""
    kp = ctx.keypoints.numpy()
    ok = [j for j in joints if kp[j, 2] > 0]
    if len(ok) < 2:
        return 1.0, ok
    with torch.no_grad():
        uv = ctx.camera.project(body25_world[ok]).numpy()
    projected = float(np.sqrt(((uv - uv.mean(0)) ** 2).sum(1).mean()))
    if projected < 1e-6:
        return 1.0, ok
    detected = float(np.sqrt(((kp[ok, :2] - kp[ok, :2].mean(0)) ** 2).sum(1).mean()))
    return float(np.clip(detected / projected, *scale_range)), ok


def _scaled_to_torso(ctx, body25_world: torch.Tensor, root: torch.Tensor, joints, scale_range) -> tuple:
    """(body25 (25, 3), root (3,)) world frame: ``body25_world`` and ``root`` scaled about the
    mean of the confident ``joints`` by ``_torso_scale`` (``scale_range`` None: unscaled). A sweep
    entry is a mean-sized body at the depth target; a child, or an adult where the target is off,
    is smaller or larger in the image, and unscaled the sweep would compare sizes instead of
    postures: a lying child seen from the side scored best lying on its back, and on its side
    once scaled."""
    if scale_range is None:
        return body25_world, root
    s, ok = _torso_scale(ctx, body25_world, joints, scale_range)
    if s == 1.0:
        return body25_world, root
    m = body25_world[ok].detach().mean(0)
    return m + s * (body25_world - m), m + s * (root - m)


def sized_betas(model, scale: float) -> torch.Tensor:
    """(1, n) betas of a body ``scale`` times the mean body's rest height (``rest_height``):
    younger (Anny's age phenotype) below 1, taller (its height phenotype) above, found by
    bisection within the shape bound; zeros for a model without those phenotypes."""
    from .plausibility import rest_height

    names = list(getattr(model, "phenotype_names", []))
    betas = torch.zeros(1, model.num_betas)
    which = "age" if scale < 1.0 else "height"
    if which not in names or scale == 1.0:
        return betas
    i = names.index(which)
    bound = 0.9 * float(getattr(model, "shape_bound", 0.5))
    goal = scale * rest_height(model, betas)
    lo, hi = (-bound, 0.0) if scale < 1.0 else (0.0, bound)
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        betas[0, i] = mid
        if rest_height(model, betas) < goal:   # the rest height grows with both phenotypes here
            lo = mid
        else:
            hi = mid
    betas[0, i] = 0.5 * (lo + hi)
    return betas


def _centre_on_torso(ctx, p: dict) -> None:
    """Move ``p``'s translation (in place) by ``_torso_shift`` of its body."""
    with torch.no_grad():
        p["transl"] += _torso_shift(ctx, ctx.model(**p).body25[0])[None]
