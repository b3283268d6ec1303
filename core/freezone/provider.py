"""The learned free-zone provider: FZNet behind the ``core.freezone.geometric`` provider protocol.

``FZNetFreeZone().compute(centre_world, frame, prep, current_vertices) -> FreeZone``:

1. inputs (docs/method.md, section A): scene-surface samples of ``prep``'s mesh inside a 1 m ball around
   ``centre_world`` (world frame, metres; the pelvis of the current fit) and the masked scan
   ``frame.scan_world``, both relative to the centre;
2. FZNet on a ``dim``^3 grid of side ``size`` around the centre (coarse-to-fine, see
   ``inference``);
3. free nodes: body channel < ``threshold``, outside the scene by ``scene_margin`` (the
   network's scene channel, or ``prep``'s scene SDF, or both: ``scene_check``), above the floor
   (``prep.floor_z``) by ``floor_margin``;
4. ``FreeZone(points, field, info)``: the free nodes (M, 3) float32 world frame, and the
   distance to them on the same grid (an exact Euclidean distance transform, equal to
   ``distance_field`` on those points), read by the fitter with trilinear lookup.

The scene and body encodings are cached per (scene, frame, centre), so recomputing the zone at
the start of a stage with an unchanged centre only costs the mask.
"""
from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from ..errors import ParameterError
from .geometric import FreeZone
from .inference import DEFAULT_FLOOR_MARGIN, DEFAULT_SCENE_MARGIN, DEFAULT_THRESHOLD, FZNetPredictor, zone_field

SCENE_CHECKS = ("network", "sdf", "both")


@dataclass(eq=False)
class FZNetFreeZone:
    """FZNet free-zone provider.

    weights: path of the .pt (None: the shipped ``assets/fznet/fznet.pt``).
    dim, size: grid nodes per axis and side in metres (reference: 64, 2.0).
    threshold: body-channel threshold, metres (reference: 1e-3 m^2 squared, ~0.032 m).
    scene_margin: metres outside the scene. floor_margin: metres above ``prep.floor_z``.
    scene_check: which scene test: the network's scene channel, the scene SDF of ``prep``, both.
    refine: coarse-to-fine grid evaluation (False: the dense grid).
    device: torch device. threads: torch CPU threads while predicting (None: unchanged).
    """

    weights: str | None = None
    dim: int = 64
    size: float = 2.0
    threshold: float = DEFAULT_THRESHOLD
    scene_margin: float = DEFAULT_SCENE_MARGIN
    floor_margin: float = DEFAULT_FLOOR_MARGIN
    scene_check: str = "network"
    refine: bool = True
    device: str = "cpu"
    threads: int | None = None
    seed: int = 0
    _predictor: FZNetPredictor | None = field(default=None, repr=False)
    _cache: OrderedDict = field(default_factory=OrderedDict, repr=False)

    def __post_init__(self):
        if self.scene_check not in SCENE_CHECKS:
            raise ParameterError(f"FZNetFreeZone.scene_check must be one of {', '.join(SCENE_CHECKS)}, got {self.scene_check!r}")
        if int(self.dim) < 4 or float(self.size) <= 0:
            raise ParameterError(f"FZNetFreeZone needs dim >= 4 and size > 0, got dim={self.dim}, size={self.size}")

    @property
    def predictor(self) -> FZNetPredictor:
        if self._predictor is None:
            self._predictor = FZNetPredictor(self.weights, device=self.device, threads=self.threads, seed=self.seed)
        return self._predictor

    def latent(self, centre_world, frame, prep):
        """The frame's (1, 2 * latent) encoding around ``centre_world`` (cached), or None when
        the masked scan is empty."""
        c = np.asarray(centre_world, np.float64).reshape(3)
        key = (id(prep), getattr(frame, "recording", None), getattr(frame, "name", None), id(frame),
               tuple(np.round(c, 4)))
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        p = self.predictor
        body = p.body_input(frame.scan_world, c)
        if body is None:
            lat = None
        else:
            skey = (id(prep), tuple(np.round(c, 4)))
            zs = self._cache.get(skey)
            if zs is None:
                zs = p.encode_scene(p.scene_input(prep.vertices, prep.faces, c, key=("prep", id(prep))))
                self._cache[skey] = zs
            lat = p.encode(None, body, scene_latent=zs)
        self._cache[key] = lat
        while len(self._cache) > 16:
            self._cache.popitem(last=False)
        return lat

    def compute(self, centre_world, frame, prep, current_vertices=None) -> FreeZone:
        """The free zone around ``centre_world`` (3,) world frame, metres (see module doc)."""
        t0 = time.perf_counter()
        c = np.asarray(centre_world, np.float64).reshape(3)
        info = {"provider": "fznet", "dim": int(self.dim)}
        lat = self.latent(c, frame, prep)
        info["encode_seconds"] = time.perf_counter() - t0
        if lat is None:
            info.update(points=0, reason="empty scan", seconds=time.perf_counter() - t0)
            return FreeZone(points=np.zeros((0, 3), np.float32), field=None, info=info)
        pred = self.predictor.predict_grid(lat, c, dim=int(self.dim), size=float(self.size), refine=self.refine,
                                           threshold=self.threshold)
        info["decode_seconds"] = pred.seconds.get("decode", 0.0)
        info["evaluated"] = int(pred.evaluated.sum())
        sdf = prep.sdf_np if self.scene_check in ("sdf", "both") else None
        mask = pred.free_mask(getattr(prep, "floor_z", None), self.threshold, self.scene_margin, self.floor_margin,
                              network_scene=self.scene_check in ("network", "both"), scene_sdf=sdf)
        points = pred.points()[mask.reshape(-1)].astype(np.float32)
        fld = zone_field(mask, pred.grid_min, pred.grid_max)
        info.update(points=int(len(points)), seconds=time.perf_counter() - t0)
        return FreeZone(points=points, field=fld, info=info)


def make_fznet_provider(cfg: dict | None = None) -> FZNetFreeZone:
    """An ``FZNetFreeZone`` from a ``[freezone]`` config table (``provider = "fznet"`` and the
    fields above; unknown keys raise ``ParameterError``)."""
    cfg = dict(cfg or {})
    cfg.pop("provider", None)
    known = {"weights", "dim", "size", "threshold", "scene_margin", "floor_margin", "scene_check", "refine", "device",
             "threads", "seed"}
    unknown = set(cfg) - known
    if unknown:
        raise ParameterError(f"unknown [freezone] keys for provider 'fznet': {', '.join(sorted(unknown))}")
    return FZNetFreeZone(**cfg)


__all__ = ["FZNetFreeZone", "make_fznet_provider"]
