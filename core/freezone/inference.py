"""FZNet inference: load weights, encode a frame, predict the free zone on a grid.

The grid is ``dim``^3 nodes on the cube [-size/2, size/2]^3 around ``centre_world`` (world
frame, metres; the reference: 64^3 on [-1, 1]^3, spacing 2/63). A node is FREE when

* body channel < ``threshold`` (the signed distance to the predicted body; 0.032 m is the
  reference's squared-distance threshold 1e-3 m^2 as a distance), and
* scene channel > ``scene_margin`` (outside the scene by that much), and
* its height above the floor (world z - ``floor_z``) > ``floor_margin``.

Coarse-to-fine evaluation (``refine=True``): the decoder first runs on every ``stride``-th node
(22^3 for 64^3); a fine node is evaluated only when its nearest coarse node's body channel is
below ``threshold + sqrt(3) * spacing + safety``. A distance function is 1-Lipschitz, so the
skipped nodes cannot be free (up to the network's own errors; ``benchmarks/bench_fznet.py``
measures the agreement with the dense grid). Skipped nodes keep their coarse value.

Weights: ``assets/fznet/fznet.pt`` (the default) plus ``fznet.json`` beside it; corrupt,
truncated or mismatched files raise ``InputFileError`` naming the file.
"""
from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..errors import InputFileError, ParameterError
from ..geometry.grid import GridGeometry
from ..paths import asset_path
from ..threads import torch_threads
from .network import FZNet, FZNetConfig

FORMAT = "fznet"
FORMAT_VERSION = 1
DEFAULT_THRESHOLD = 0.032      # metres; the reference's 1e-3 m^2 on squared distances
DEFAULT_SCENE_MARGIN = 0.005   # metres outside the scene
DEFAULT_FLOOR_MARGIN = 0.1     # metres above the floor (reference)


def default_weights_path() -> Path:
    return asset_path("fznet/fznet.pt")


def sidecar_path(weights_path) -> Path:
    return Path(weights_path).with_suffix(".json")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# -- saving and loading ----------------------------------------------------------------------------
def save_fznet(model: FZNet, path, info: dict | None = None, half: bool = True) -> Path:
    """Write ``model``'s weights (float16 unless ``half=False``) and config to ``path`` (.pt),
    and a JSON sidecar (config, ``info``, sha256 of the .pt) beside it; both atomically."""
    import io

    from ..data.atomic import atomic_write_bytes, atomic_write_json

    path = Path(path)
    sd = {k: (v.detach().cpu().half() if half and v.is_floating_point() else v.detach().cpu())
          for k, v in model.state_dict().items()}
    blob = {"format": FORMAT, "format_version": FORMAT_VERSION, "config": model.config.to_dict(),
            "dtype": "float16" if half else "float32", "state_dict": sd, "info": json.loads(json.dumps(info or {}))}
    buf = io.BytesIO()
    torch.save(blob, buf)
    atomic_write_bytes(path, buf.getvalue())
    side = {"format": FORMAT, "format_version": FORMAT_VERSION, "weights": path.name,
            "sha256": _sha256(path), "bytes": path.stat().st_size, "config": model.config.to_dict(),
            "info": info or {}}
    atomic_write_json(sidecar_path(path), side)
    return path


def load_fznet(path=None, device="cpu", check_sidecar: bool = True) -> FZNet:
    """Load FZNet weights (default: the shipped ``assets/fznet/fznet.pt``) in eval mode, float32.

    Raises ``InputFileError`` naming the file when it is missing, unreadable, truncated,
    corrupt, not FZNet weights, of an unknown format version, has a bad config, tensors of the
    wrong names or shapes, non-finite values, or disagrees with its ``fznet.json`` sidecar
    (config or sha256)."""
    path = Path(path) if path is not None else default_weights_path()
    if not path.is_file():
        raise InputFileError(path, "FZNet weights not found (train them with `fz train`, see assets/fznet/MODEL_CARD.md)")
    side = sidecar_path(path)
    side_data = None
    if check_sidecar and side.is_file():
        try:
            side_data = json.loads(side.read_text(encoding="utf-8"))
            if not isinstance(side_data, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError, UnicodeDecodeError) as e:
            raise InputFileError(side, f"cannot read the FZNet sidecar JSON ({e})") from e
        sha = side_data.get("sha256")
        if sha and sha != _sha256(path):
            raise InputFileError(path, f"does not match its sidecar {side.name} (sha256 differs: truncated, corrupt or "
                                 "replaced weights)")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # zip / pickle / EOF / runtime errors all mean a broken file
        raise InputFileError(path, f"cannot read the FZNet weights ({type(e).__name__}: {e})") from e
    if not isinstance(blob, dict) or blob.get("format") != FORMAT or "state_dict" not in blob or "config" not in blob:
        raise InputFileError(path, "not an FZNet weights file (expected a dict with format='fznet', config, state_dict)")
    if blob.get("format_version") != FORMAT_VERSION:
        raise InputFileError(path, f"FZNet weights format version {blob.get('format_version')!r}, this code reads {FORMAT_VERSION}")
    try:
        config = FZNetConfig.from_dict(dict(blob["config"]))
    except (ParameterError, TypeError, ValueError) as e:
        raise InputFileError(path, f"bad FZNet config in the weights ({e})") from e
    if side_data is not None and "config" in side_data and side_data["config"] != config.to_dict():
        diff = sorted(k for k in set(side_data["config"]) | set(config.to_dict())
                      if side_data["config"].get(k) != config.to_dict().get(k))
        raise InputFileError(side, f"config does not match the weights in {path.name} (differs in: {', '.join(diff)})")
    model = FZNet(config)
    expected = model.state_dict()
    sd = blob["state_dict"]
    if not isinstance(sd, dict):
        raise InputFileError(path, "state_dict is not a dict of tensors")
    missing = sorted(set(expected) - set(sd))
    extra = sorted(set(sd) - set(expected))
    bad = [f"{k} {tuple(sd[k].shape)} != {tuple(expected[k].shape)}" for k in expected
           if k in sd and (not isinstance(sd[k], torch.Tensor) or tuple(sd[k].shape) != tuple(expected[k].shape))]
    if missing or extra or bad:
        parts = []
        if missing:
            parts.append("missing " + ", ".join(missing[:4]) + (" ..." if len(missing) > 4 else ""))
        if extra:
            parts.append("unexpected " + ", ".join(extra[:4]) + (" ..." if len(extra) > 4 else ""))
        if bad:
            parts.append("wrong shapes: " + "; ".join(bad[:3]) + (" ..." if len(bad) > 3 else ""))
        raise InputFileError(path, "weights do not fit the FZNet config (" + "; ".join(parts) + ")")
    sd = {k: v.float() if v.is_floating_point() else v for k, v in sd.items()}
    if not all(torch.isfinite(v).all() for v in sd.values() if v.is_floating_point()):
        raise InputFileError(path, "FZNet weights contain NaN or infinite values")
    model.load_state_dict(sd, strict=True)
    model.info = dict(blob.get("info") or {})
    model.weights_path = path
    return model.to(device).eval()


# -- prediction ------------------------------------------------------------------------------------
@dataclass(eq=False)
class GridPrediction(GridGeometry):
    """Predicted channels on a grid. values: (D, D, D, 2) float32 [body, scene] signed distances,
    metres (coarse values at skipped nodes); evaluated: (D, D, D) bool, nodes the decoder ran on;
    grid_min / grid_max: (3,) world frame, metres; seconds: timings."""

    values: np.ndarray
    evaluated: np.ndarray
    grid_min: np.ndarray
    grid_max: np.ndarray
    seconds: dict = field(default_factory=dict)

    def free_mask(self, floor_z: float | None, threshold: float = DEFAULT_THRESHOLD,
                  scene_margin: float = DEFAULT_SCENE_MARGIN, floor_margin: float = DEFAULT_FLOOR_MARGIN,
                  network_scene: bool = True, scene_sdf=None) -> np.ndarray:
        """(D, D, D) bool free-zone nodes: body channel < threshold, outside the scene by
        ``scene_margin`` (by the network's scene channel when ``network_scene``, and/or by
        ``scene_sdf``, a callable (N, 3) world -> (N,) signed distance), and higher than
        ``floor_margin`` above ``floor_z`` (None: no floor test)."""
        m = self.values[..., 0] < threshold
        if network_scene:
            m &= self.values[..., 1] > scene_margin
        if floor_z is not None:
            z = np.linspace(self.grid_min[2], self.grid_max[2], self.dim)
            m &= (z > float(floor_z) + floor_margin)[None, None, :]
        if scene_sdf is not None and m.any():
            idx = np.flatnonzero(m)
            ok = np.asarray(scene_sdf(self.points()[idx])) > scene_margin
            m.reshape(-1)[idx[~ok]] = False
        return m


def _coarse_stride(dim: int) -> int:
    for s in (3, 4, 2, 5, 7):
        if (dim - 1) % s == 0 and (dim - 1) // s >= 4:
            return s
    return 1


class FZNetPredictor:
    """A loaded FZNet plus the input preparation of docs/method.md, section A (deterministic: ``seed``).

    model: an ``FZNet`` or a weights path (None: the shipped weights).
    threads: torch CPU threads while predicting (None: leave as is).
    """

    def __init__(self, model=None, device="cpu", threads: int | None = None, seed: int = 0,
                 scene_radius: float = 1.0, scan_radius: float = 1.0, chunk: int = 65536):
        self.device = torch.device(device)
        self.model = model if isinstance(model, FZNet) else load_fznet(model, device=self.device)
        self.model.to(self.device).eval()
        self.config: FZNetConfig = self.model.config
        self.threads, self.seed, self.chunk = threads, int(seed), int(chunk)
        self.scene_radius, self.scan_radius = float(scene_radius), float(scan_radius)
        self._tri: dict = {}

    # -- inputs (world frame in, pelvis-centred out) --------------------------------------------
    def scene_input(self, vertices, faces, centre_world, key=None) -> np.ndarray:
        """(scene_points, 3) float32 scene-surface samples inside the ball, relative to the centre."""
        from .dataset import mesh_triangles, scene_points_in_ball

        k = key if key is not None else (id(vertices), len(faces))
        if k not in self._tri:
            if len(self._tri) > 8:
                self._tri.clear()
            self._tri[k] = mesh_triangles(vertices, faces)
        tri, area = self._tri[k]
        c = np.asarray(centre_world, np.float64).reshape(3)
        rng = np.random.default_rng(self.seed)
        pts = scene_points_in_ball(tri, area, c, self.scene_radius, self.config.scene_points, rng)
        return (pts - c).astype(np.float32)

    def body_input(self, scan_world, centre_world) -> np.ndarray | None:
        """(body_points, 3) float32 masked-scan samples relative to the centre; None if empty."""
        from .dataset import masked_scan

        s = masked_scan(scan_world, self.scan_radius)
        if len(s) == 0:
            return None
        rng = np.random.default_rng(self.seed + 1)
        c = np.asarray(centre_world, np.float64).reshape(3)
        return (s[rng.integers(0, len(s), self.config.body_points)] - c).astype(np.float32)

    def _threads(self):
        return torch_threads(self.threads)

    @torch.no_grad()
    def encode_scene(self, scene_local: np.ndarray) -> torch.Tensor:
        with self._threads():
            return self.model.encode_scene(torch.as_tensor(scene_local, device=self.device)[None])

    @torch.no_grad()
    def encode(self, scene_local: np.ndarray, body_local: np.ndarray, scene_latent: torch.Tensor | None = None):
        """(1, 2 * latent) latent of one frame; pass ``scene_latent`` to reuse a scene encoding."""
        with self._threads():
            zs = scene_latent if scene_latent is not None else self.model.encode_scene(
                torch.as_tensor(scene_local, device=self.device)[None])
            zb = self.model.encode_body(torch.as_tensor(body_local, device=self.device)[None], zs)
            return torch.cat([zs, zb], dim=-1)

    @torch.no_grad()
    def decode(self, latent: torch.Tensor, queries_local: np.ndarray) -> np.ndarray:
        """(Q, 2) float32 predictions at ``queries_local`` (Q, 3), in chunks."""
        q = torch.as_tensor(np.asarray(queries_local, np.float32), device=self.device)
        out = []
        with self._threads():
            for part in torch.split(q, self.chunk):
                out.append(self.model.decode(latent, part[None])[0].float().cpu())
        return torch.cat(out).numpy() if out else np.zeros((0, 2), np.float32)

    def predict_grid(self, latent: torch.Tensor, centre_world, dim: int = 64, size: float = 2.0,
                     refine: bool = True, threshold: float = DEFAULT_THRESHOLD, safety: float = 0.01) -> GridPrediction:
        """Both channels on a ``dim``^3 grid of side ``size`` around ``centre_world``."""
        t0 = time.perf_counter()
        c = np.asarray(centre_world, np.float64).reshape(3)
        half = size / 2.0
        axis = np.linspace(-half, half, int(dim))
        stride = _coarse_stride(int(dim)) if refine else 1
        values = np.empty((dim, dim, dim, 2), np.float32)
        evaluated = np.zeros((dim, dim, dim), bool)
        secs = {}
        if stride == 1:
            g = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
            values[:] = self.decode(latent, g).reshape(dim, dim, dim, 2)
            evaluated[:] = True
        else:
            ca = axis[::stride]
            cg = np.stack(np.meshgrid(ca, ca, ca, indexing="ij"), -1).reshape(-1, 3)
            n = len(ca)
            coarse = self.decode(latent, cg).reshape(n, n, n, 2)
            secs["coarse"] = time.perf_counter() - t0
            near = np.rint(np.arange(dim) / stride).astype(np.int64)
            values[:] = coarse[near[:, None, None], near[None, :, None], near[None, None, :]]
            h = size / (dim - 1)
            # farthest a fine node is from its nearest coarse node: half a stride per axis
            reach = math.sqrt(3.0) * h * (stride // 2)
            bound = threshold + reach + safety
            cand = values[..., 0] < bound
            cand[::stride, ::stride, ::stride] = False
            idx = np.flatnonzero(cand)
            if len(idx):
                i, j, k = np.unravel_index(idx, (dim, dim, dim))
                q = np.stack([axis[i], axis[j], axis[k]], 1)
                values.reshape(-1, 2)[idx] = self.decode(latent, q)
            evaluated[::stride, ::stride, ::stride] = True
            evaluated.reshape(-1)[idx] = True
        secs["decode"] = time.perf_counter() - t0
        return GridPrediction(values=values, evaluated=evaluated, grid_min=c - half, grid_max=c + half, seconds=secs)


def zone_field(mask: np.ndarray, grid_min, grid_max):
    """The unsigned distance (metres) from every node to the nearest free node, as a
    ``DenseGrid`` on the same grid (``core.geometry.nearest.mask_distance_field``: the same
    numbers as ``distance_field`` on the free nodes). None when the mask is empty."""
    from ..geometry.nearest import mask_distance_field

    if not mask.any():
        return None
    return mask_distance_field(mask, grid_min, grid_max)


__all__ = ["FZNetPredictor", "GridPrediction", "load_fznet", "save_fznet", "zone_field", "default_weights_path",
           "DEFAULT_THRESHOLD", "DEFAULT_SCENE_MARGIN", "DEFAULT_FLOOR_MARGIN"]
