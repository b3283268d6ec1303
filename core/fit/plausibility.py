"""Is a fitted body a plausible human? (docs/method.md, section D: plausible bodies).

A fit that fights its data ends with a shape pushed to the bound of the body model's range, a
body taller or shorter than people are, or joints bent past their limits. ``check_body`` names
each such finding; the fit then takes its next hypothesis, and a body that no hypothesis makes
plausible is written with the flag ``implausible``, never silently.

The range is the body model's, narrowed by ``[plausibility]`` (``PlausibilityConfig``):
betas within ``beta_bound_factor`` times the model's ``shape_bound`` (Anny: 0.5, its phenotypes
are betas + 0.5 in [0, 1]; SMPL-X: 3 standard deviations), the rest height (the body's vertical extent with zero pose) within ``height_range``
metres, and no joint angle beyond its limit by more than ``limit_margin`` radians.

``check_support`` adds the scene: people rest on something (a floor, a seat, a bed), so a body
whose every vertex is more than ``max_float`` metres from the scene floats, and one with a vertex
more than ``max_sink`` metres inside the scene has sunk into the furniture (the scene's signed
distance field, negative inside). Such a body is a human-range body that does not rest on the
scene: a hypothesis that fails either check loses to one that passes both, and a written body
that fails only this one is flagged ``unsupported``, not ``implausible``. The synthetic
ground-truth bodies are within 3 cm of their scene by the SDF grid (docs/method.md, section D:
support).
"""
from __future__ import annotations

import numpy as np
import torch

from .config_schema import PlausibilityConfig


def rest_height(model, betas: torch.Tensor) -> float:
    """Metres: the vertical (canonical +y) extent of the body ``betas`` (1, n) with zero pose."""
    with torch.no_grad():
        v = model(betas=betas.reshape(1, -1)).vertices[0]
    return float(v[:, 1].max() - v[:, 1].min())


def check_body(model, params: dict, cfg: PlausibilityConfig) -> list[str]:
    """The reasons (empty: plausible) why the body of ``params`` ((1, n) tensors) is outside the
    configured human range, each one line naming the quantity and the range."""
    if not cfg.use:
        return []
    reasons = []
    betas = params["betas"].detach().reshape(-1)
    worst = float(betas.abs().max()) if len(betas) else 0.0
    limit = cfg.beta_bound_factor * float(getattr(model, "shape_bound", 0.5))
    if worst > limit:
        reasons.append(f"shape past the model's range (|beta| {worst:.3f} > {limit:.2f})")
    h = rest_height(model, params["betas"].detach())
    lo, hi = cfg.height_range
    if not lo <= h <= hi:
        reasons.append(f"height {h:.2f} m outside {lo}-{hi} m")
    limits = model.joint_limits()   # (J, 3, 2) radians or empty
    if limits is not None and len(limits):
        pose = params["body_pose"].detach().reshape(-1, 3)[: len(limits)]
        over = torch.maximum(limits[..., 0] - pose, pose - limits[..., 1]).max()
        if float(over) > cfg.limit_margin:
            reasons.append(f"a joint {float(over):.2f} rad past its limit (> {cfg.limit_margin})")
    return reasons


def support_distances(vertices_world: np.ndarray, sdf) -> tuple[float, float]:
    """(gap, sink) metres of body ``vertices_world`` (V, 3) against the scene ``sdf`` ((N, 3) ->
    (N,) metres, negative inside): gap = the nearest vertex's distance to the scene (0 when a vertex
    is inside), sink = the deepest vertex's depth inside it (0 when none is)."""
    d = np.asarray(sdf(np.asarray(vertices_world, np.float64).reshape(-1, 3)), np.float64)
    if d.size == 0:
        return 0.0, 0.0
    return max(float(d.min()), 0.0), max(float(-d.min()), 0.0)


def check_support(vertices_world: np.ndarray, sdf, cfg: PlausibilityConfig) -> list[str]:
    """The reasons (empty: none) why the body floats above or has sunk into the scene (``sdf`` as
    in ``support_distances``; None: no scene, nothing checked)."""
    if not cfg.use or sdf is None:
        return []
    gap, sink = support_distances(vertices_world, sdf)
    reasons = []
    if cfg.max_float > 0 and gap > cfg.max_float:
        reasons.append(f"floating: {gap * 100:.0f} cm from the nearest scene surface (> {cfg.max_float * 100:.0f} cm)")
    if cfg.max_sink > 0 and sink > cfg.max_sink:
        reasons.append(f"sunk {sink * 100:.0f} cm into the scene (> {cfg.max_sink * 100:.0f} cm)")
    return reasons
