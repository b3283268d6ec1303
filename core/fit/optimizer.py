"""One optimisation stage: L-BFGS (strong-Wolfe line search) in outer steps, with early stopping
and a guard against NaN / divergence.

``run_stage`` knows nothing about bodies: it gets the parameter tensors to optimise, a ``loss_fn()``
returning a 0-d tensor, and a ``refresh()`` run before every outer step (visibility, ...).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import torch


@dataclass
class StageReport:
    """What a stage did. losses: loss after each outer step (the first entry is the start).
    evaluations: loss evaluations (closure calls). stopped: 'converged' | 'max_outer' | 'diverged'.
    seconds: wall time."""

    losses: list = field(default_factory=list)
    evaluations: int = 0
    stopped: str = ""
    seconds: float = 0.0


def _snapshot(tensors):
    return [t.detach().clone() for t in tensors]


def _restore(tensors, snap):
    with torch.no_grad():
        for t, s in zip(tensors, snap):
            t.copy_(s)


def _finite(tensors) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in tensors)


def run_stage(tensors: list[torch.Tensor], loss_fn, refresh=None, max_outer: int = 3, max_iter: int = 10,
              history: int = 100, lr: float = 1.0, rel_tol: float = 1e-4,
              divergence_factor: float = 100.0, tolerance_grad: float = 1e-7) -> StageReport:
    """Minimise ``loss_fn()`` over ``tensors`` (leaf tensors, modified in place).

    Up to ``max_outer`` outer steps, each ``refresh()`` then one ``torch.optim.LBFGS.step`` of up
    to ``max_iter`` iterations (``history``-long memory, strong-Wolfe line search, step ``lr``).
    Stops early when an outer step changes the loss by less than ``rel_tol`` relatively. After an
    outer step whose loss or parameters are not finite, or whose loss exceeds
    ``divergence_factor`` times the stage's starting loss, the last good parameters are restored
    and the stage stops with ``stopped = 'diverged'``.
    """
    rep = StageReport()
    t0 = time.perf_counter()
    for t in tensors:
        t.requires_grad_(True)
    if refresh is not None:
        refresh()
    with torch.no_grad():
        try:
            start = float(loss_fn())
        except (RuntimeError, ValueError):
            start = float("nan")
    rep.losses.append(start)
    if not math.isfinite(start):
        rep.stopped = "diverged"
        rep.seconds = time.perf_counter() - t0
        return rep
    opt = torch.optim.LBFGS(tensors, lr=lr, max_iter=max_iter, history_size=history,
                            line_search_fn="strong_wolfe", tolerance_grad=tolerance_grad,
                            tolerance_change=1e-12)
    count = [0]
    last: list = [None, None]   # the loss of the closure's latest call and the parameters it saw

    def closure():
        opt.zero_grad(set_to_none=True)
        loss = loss_fn()
        count[0] += 1
        last[0], last[1] = float(loss.detach()), _snapshot(tensors)
        if not torch.isfinite(loss):
            # hand L-BFGS a huge finite value so its line search backs off instead of spreading NaN
            return loss.detach().new_tensor(1e30).requires_grad_(True) * 1.0
        loss.backward()
        for t in tensors:
            if t.grad is not None:
                torch.nan_to_num_(t.grad, nan=0.0, posinf=0.0, neginf=0.0)
        return loss

    def loss_now() -> float:
        """The loss at the current parameters: the closure's latest value when it was taken
        there (the line search's accepted point usually is its last trial), else a forward pass."""
        if last[1] is not None and all(torch.equal(t.detach(), s) for t, s in zip(tensors, last[1])):
            return float(last[0])
        with torch.no_grad():
            try:
                return float(loss_fn()) if _finite(tensors) else float("nan")
            except (RuntimeError, ValueError):
                return float("nan")

    good = _snapshot(tensors)
    prev = start
    rep.stopped = "max_outer"
    for outer in range(max_outer):
        if outer > 0 and refresh is not None:
            refresh()
            last[1] = None   # the refresh changed the energy: no value of before it is current
        try:
            first = opt.step(closure)   # its first evaluation: the loss where the step starts
        except (RuntimeError, ValueError):  # e.g. a linear-algebra failure on wild parameters
            _restore(tensors, good)
            rep.stopped = "diverged"
            break
        if outer > 0 and refresh is not None:
            prev = float(first.detach())
            if not math.isfinite(prev) or prev >= 1e30:   # not finite after the refresh
                _restore(tensors, good)
                break
        cur = loss_now()
        if not math.isfinite(cur) or cur > divergence_factor * max(abs(start), 1e-12):
            _restore(tensors, good)
            rep.stopped = "diverged"
            break
        rep.losses.append(cur)
        good = _snapshot(tensors)
        if abs(prev - cur) <= rel_tol * max(abs(prev), 1e-12):
            rep.stopped = "converged"
            break
        prev = cur
    rep.evaluations = count[0]
    rep.seconds = time.perf_counter() - t0
    return rep
