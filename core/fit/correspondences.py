"""Nearest-point correspondences of the depth and TSV terms, refreshed once per outer step.

Exact nearest neighbours cost a k-d query per evaluation, and a k-d BUILD per evaluation when
the targets move (the body): about 2 ms each for a few thousand points, most of an evaluation.
In ``candidates`` mode each query point gets its ``k`` nearest targets at every refresh (the start
of an outer step, where visibility is refreshed too); an evaluation then takes, in torch, the
nearest of those ``k`` (a gather and a min: ~0.1 ms). That is exact at the refresh and stays
exact while each point's true nearest is among its ``k`` candidates. When the targets are body
points they are indexed by body point, so the candidates move with the body.

``exact`` mode keeps a k-d query (and build) per evaluation. The mode is chosen per pairing
(config ``terms.nearest`` for the depth terms, ``tsv.nearest`` for the TSV terms): measured on the
tuning frames, candidates cost the depth terms accuracy (the scan needs millimetre matching and
the visible set shifts as the body turns), while the TSV terms (10 cm scale, points fuzzy by
construction) keep theirs.

The four pairings (queries -> targets): ``s2m`` scan -> visible dense body surface, ``m2s``
visible body vertices -> scan, ``sv2m`` TSV -> body points, ``m2sv`` body points -> TSV.
All points world frame, metres; squared distances in m^2.
"""
from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

MODES = ("candidates", "exact")


def knn(targets, queries, k: int, tree=None) -> torch.Tensor:
    """(N, k') int64 indices of the k' = min(k, M) nearest of ``targets`` (M, 3) for each of
    ``queries`` (N, 3) (numpy or detached torch); ``tree``: a prebuilt cKDTree of the targets."""
    t = np.asarray(targets.detach().cpu().numpy() if isinstance(targets, torch.Tensor) else targets, np.float64)
    q = np.asarray(queries.detach().cpu().numpy() if isinstance(queries, torch.Tensor) else queries, np.float64)
    k = max(1, min(int(k), len(t)))
    idx = (tree or cKDTree(t)).query(q, k=k, workers=1)[1]
    return torch.as_tensor(np.asarray(idx, np.int64).reshape(len(q), k))


def candidate_sq(x: torch.Tensor, y: torch.Tensor, cand: torch.Tensor) -> torch.Tensor:
    """(N,) squared distance from each of ``x`` (N, 3) to the nearest of its candidates
    ``y[cand[i]]`` (``cand`` (N, k) into ``y`` (M, 3)); differentiable w.r.t. ``x`` and ``y``.

    The nearest candidate is picked without autograd and only it is gathered with a gradient:
    the same values and gradients as a min over all k (whose gradient reaches the minimum
    only), with a backward pass over N points instead of N x k."""
    with torch.no_grad():
        # index_select on the flat index and a matmul for the 3-sum: the same arithmetic as
        # ``((x[:, None] - y[cand]) ** 2).sum(-1)``, in 0.36 instead of 0.61 ms for 3000 x 8
        n, k = cand.shape
        d = y.detach().index_select(0, cand.reshape(-1)).view(n, k, 3) - x.detach().unsqueeze(1)
        j = (d * d).matmul(d.new_ones(3)).argmin(1)
        idx = cand.gather(1, j[:, None])[:, 0]
    return ((x - y[idx]) ** 2).sum(-1)


def exact_sq(x: torch.Tensor, y: torch.Tensor, tree=None) -> torch.Tensor:
    """(N,) squared distance from each of ``x`` (N, 3) to its nearest point of ``y`` (M, 3)
    (k-d tree of ``y.detach()`` unless ``tree`` is given); differentiable w.r.t. both."""
    idx = knn(y, x, 1, tree=tree)[:, 0]
    return ((x - y[idx]) ** 2).sum(-1)


class Correspondences:
    """The nearest-point queries of one stage's energy.

    modes: pairing -> 'candidates' or 'exact' (absent: exact); k: candidates per query point. ``refresh`` is called with the
    current (detached) points at the start of every outer step; ``sq(pair, x, y)`` gives the
    (N,) squared distances of the pairing ``pair`` for the current queries ``x`` and targets
    ``y``, where a fixed side is the same tensor as at the refresh (the scan or the TSV).
    ``trees``: prebuilt k-d trees of the fixed targets by pairing (``m2s``: the scan's,
    ``m2sv``: the TSV's).
    """

    def __init__(self, modes: dict | None = None, k: int = 8, trees: dict | None = None):
        self.modes = dict(modes or {})
        for pair, mode in self.modes.items():
            if mode not in MODES:
                from ..errors import ParameterError

                raise ParameterError(f"nearest-point mode of {pair} (terms.nearest / tsv.nearest) must be one of "
                                     f"{MODES}, got {mode!r}")
        self.k = int(k)
        self.trees = dict(trees or {})
        self.cand: dict[str, torch.Tensor] = {}

    def uses_candidates(self, *pairs) -> bool:
        return any(self.modes.get(p) == "candidates" for p in pairs)

    def refresh(self, pair: str, x, y) -> None:
        """Candidates of the pairing ``pair`` for queries ``x`` (N, 3) among targets ``y`` (M, 3)."""
        if self.modes.get(pair) != "candidates":
            return
        if len(x) == 0 or len(y) == 0:
            self.cand.pop(pair, None)
            return
        self.cand[pair] = knn(y, x, self.k, tree=self.trees.get(pair))

    def sq(self, pair: str, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """(N,) squared distances of ``pair`` (see the class docstring)."""
        cand = self.cand.get(pair)
        if cand is not None and len(cand) == len(x):
            return candidate_sq(x, y, cand)
        return exact_sq(x, y, tree=self.trees.get(pair))
