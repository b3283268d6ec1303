"""Initial global orientation and translation (docs/method.md, section D: the initialisation).

The body starts upright (canonical +y -> world up) facing the camera horizontally, its root at the
depth target (the TSV mean for ours, the scan mean for PROX-D / SMPLify-D, or, without a scan, a
point on the ray through the 2D torso at a depth guessed from the shoulder width). Orientation
and translation are then fitted to the 2D shoulders and hips with a prior pulling the root's
camera depth to the target's. The start heading: with ``init.yaw_sweep_deg`` > 0, the best of a
coarse sweep of headings about the vertical (one forward pass each; the reference starts facing the
camera only, which cannot reach side views); else facing the camera. When the 2D shoulders are
closer than the flip threshold (a body seen from the side), the start turned 180 degrees is
fitted as well (the flip test) and the lower loss wins.
"""
from __future__ import annotations

from typing import cast

import numpy as np
import torch

from ..body.rotations import matrix_to_axis_angle
from . import terms as T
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
    'prone' (lying face down)."""
    if posture == "upright":
        return R_upright
    from scipy.spatial.transform import Rotation

    left = R_upright[:, 0]
    angle = {"supine": -np.pi / 2, "prone": np.pi / 2}.get(posture)
    if angle is None:
        from ..errors import ParameterError

        raise ParameterError(f"init.postures: unknown posture '{posture}' (upright, supine, prone)")
    return Rotation.from_rotvec(left * angle).as_matrix() @ R_upright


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


def _torso_loss(ctx, p, target, icfg, joints=TORSO):
    """loss_fn() of the init stage: 2D ``joints`` (default shoulders + hips) and the depth prior,
    for params ``p``."""
    model, cam = ctx.model, ctx.camera
    w = icfg.weights
    kpw = torch.zeros(25)
    kpw[list(joints)] = 1.0
    tgt = torch.as_tensor(target, dtype=torch.float32)
    sigma = ctx.cfg.terms.kp_sigma

    def loss_fn():
        out = model(**p)
        kp = T.keypoints_2d(cam.project(out.body25[0]), ctx.keypoints, kpw, sigma) * (25.0 / len(joints))
        return w.keypoints * kp + w.depth_prior * T.depth_prior(out.joints[0, 0], tgt, cam)

    return loss_fn


def _fit_orient(ctx, p, target, icfg, ocfg):
    """Fit global_orient + transl to the 2D torso + depth prior; returns (params, loss, report)."""
    loss_fn = _torso_loss(ctx, p, target, icfg)

    rep = run_stage([p["global_orient"], p["transl"]], loss_fn, max_outer=1,
                    max_iter=icfg.max_iter, history=ocfg.history, lr=ocfg.lr, rel_tol=ocfg.rel_tol,
                    divergence_factor=ocfg.divergence_factor)
    for t in (p["global_orient"], p["transl"]):
        t.requires_grad_(False)
    return p, rep.losses[-1], rep


def initialise(ctx, frame, base: dict) -> tuple[dict, dict]:
    """Initial parameters (dict of (1, n) tensors) and an info dict (target, flip test, reports)."""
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
    # coarse sweep of postures x headings (one forward pass each), scored on torso + face
    # keypoints, then L-BFGS on the torso from the best one
    select = TORSO + FACE
    step = icfg.yaw_sweep_deg
    postures = list(icfg.postures)
    start = (R0, 0.0)
    if step > 0 or len(postures) > 1:
        sweep = []
        for posture in postures:
            Rp = posture_rotation(R0, up, posture)
            for y in (np.arange(0.0, 360.0, step) if step > 0 else [0.0]):
                Ry = turn_about(Rp, up, np.deg2rad(y))
                q = _init_params(ctx.model, Ry, target, base)
                with torch.no_grad():
                    sweep.append((float(_torso_loss(ctx, q, target, icfg, select)()), posture, float(y), Ry))
        best_s = min(sweep, key=lambda t: t[0])
        start = (best_s[3], best_s[2])
        info["sweep_best"] = {"posture": best_s[1], "yaw_deg": best_s[2], "loss": best_s[0]}
    R_start, yaw = start
    # the flip test: the start turned 180 degrees about the vertical as well -- when the shoulders
    # are close (as in the reference), or always with ``init.always_flip`` (2D cannot tell a body from its
    # mirror turned about the vertical; the first stage, with every keypoint, decides)
    flip = close or icfg.always_flip
    starts = [(R_start, yaw)] + ([(turn_about(R_start, up, np.pi), yaw + 180.0)] if flip else [])
    tried, fitted = [], []
    best: tuple[dict, float, float] | None = None   # (params, loss, yaw_deg) of the best start
    seconds, evals = 0.0, 0
    for Rs, y in starts:
        q = _init_params(ctx.model, Rs, target, base)
        q, _, rep_q = _fit_orient(ctx, q, target, icfg, ocfg)
        with torch.no_grad():  # choose on torso + face: the face tells a side view's facing
            loss_q = float(_torso_loss(ctx, q, target, icfg, select)())
        seconds += rep_q.seconds
        evals += rep_q.evaluations
        tried.append({"yaw_deg": float(y), "loss": loss_q})
        fitted.append((loss_q, q))
        if best is None or loss_q < best[1]:
            best = (q, loss_q, y)
    p, loss, chosen = cast(tuple[dict, float, float], best)   # set: ``starts`` is never empty
    info.update(fitted=True, loss=loss, evaluations=evals, seconds=seconds, flip_tested=close, starts=tried,
                chosen_yaw_deg=float(chosen), flipped=bool(close and chosen != yaw))
    if flip:
        info["flip_loss"] = [t["loss"] for t in tried if t["yaw_deg"] != chosen][0]
    info["candidates"] = [q for _, q in sorted(fitted, key=lambda t: t[0])]
    return p, info
