"""FZNet training data from any PROX-layout set with ground-truth bodies (docs/method.md, section A).

Per frame, centred on the pelvis (``body25_world[8]``, mid_hip; world frame, no scaling):

* scene points: area-weighted samples of the scene mesh SURFACE inside a ``scene_radius`` ball
  (synthetic scenes are boxes with few vertices, so vertices alone would not do);
* body points: the masked depth scan (``Frame.scan_world``) without the points farther than
  ``scan_radius`` from the scan centroid;
* targets for any query: channel 0 = signed distance to the true body surface (igl, exact,
  pseudonormal sign: negative inside the body), channel 1 = signed distance to the scene (the
  dataset's ``sdf/`` grid, trilinear; negative inside furniture);
* queries (drawn afresh every time a sample is drawn): 95 % near surfaces -- true body surface
  samples and scene surface samples plus N(0, 0.02^2) and N(0, 0.002^2) noise, a quarter each --
  and 5 % uniform in [-1, 1]^3; random rotation about the world up axis (z) and a small random
  shift of the centre (robustness to the pelvis of a fit being off).

``build_cache`` precomputes the per-frame arrays once into one ``.npz`` (under
``core.paths.cache_dir() / "fznet"`` or a given folder), keyed by the data set's ground-truth
files and the data settings, so epochs only draw queries and evaluate exact distances.
"""
from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import InputFileError, ParameterError
from .network import check_config_keys

log = logging.getLogger(__name__)

CACHE_VERSION = 2
MID_HIP = 8  # BODY_25 index of the pelvis


@dataclass
class DataConfig:
    """How samples are made (distances in metres).

    scene_radius: scene points inside this ball around the centre [reference: 1 m].
    scan_radius: scan points farther than this from the scan centroid are dropped [1 m].
    scene_cache / scan_cache / body_cache: points kept per frame in the cache (scene surface,
    scan, true body surface); samples draw from them with replacement.
    queries: queries per training sample [reference: 20,000].
    uniform_fraction: share of uniform queries in [-1, 1]^3 [reference: 0.05].
    wide_sigma / wide_fraction: a share of queries at true body surface samples + N(0, wide^2)
    (not in the reference: it supervises the 5-30 cm band around the body, where a sparsely
    supervised network blurs the body into a blob). The rest is split evenly over body / scene
    surface samples with ``sigmas`` noise. (Reference: 95 % near surfaces, 5 % uniform; with
    the few optimiser steps a CPU hour allows, 65 % near / 20 % wide / 15 % uniform halves the
    size of the predicted zone at equal recall -- see the model card.)
    rotate: random rotation about the world z axis when training.
    jitter: std of a random shift of the centre when training (0 = the reference).
    min_scan_points: frames with fewer scan points are skipped.
    """

    scene_radius: float = 1.0
    scan_radius: float = 1.0
    scene_cache: int = 8192
    scan_cache: int = 4096
    body_cache: int = 4096
    queries: int = 2048
    uniform_fraction: float = 0.15
    sigmas: tuple = (0.02, 0.002)
    wide_sigma: float = 0.06
    wide_fraction: float = 0.2
    rotate: bool = True
    jitter: float = 0.03
    min_scan_points: int = 32

    def to_dict(self) -> dict:
        d = asdict(self)
        d["sigmas"] = list(self.sigmas)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "DataConfig":
        check_config_keys(cls, d, "FZNet data config")
        d = dict(d)
        if "sigmas" in d:
            d["sigmas"] = tuple(float(s) for s in d["sigmas"])
        return cls(**d)

    def cache_key(self) -> dict:
        """The settings that change what the cache holds."""
        return {k: getattr(self, k) for k in ("scene_radius", "scan_radius", "scene_cache", "scan_cache",
                                              "body_cache", "min_scan_points")}


# -- geometry helpers (shared with inference) ---------------------------------------------------
def rot_z(theta: float) -> np.ndarray:
    """(3, 3) rotation by ``theta`` radians about the world z (up) axis."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def mesh_triangles(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """(F, 3, 3) float64 triangles and their (F,) areas."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces, np.int64)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return tri, area


def sample_triangles(tri: np.ndarray, area: np.ndarray, n: int, rng) -> np.ndarray:
    """``n`` points uniform over the area of triangles ``tri`` (F, 3, 3)."""
    if n <= 0 or len(tri) == 0 or area.sum() <= 0:
        return np.zeros((0, 3))
    idx = rng.choice(len(tri), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    t = tri[idx]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def triangles_near(tri: np.ndarray, centre, radius: float) -> np.ndarray:
    """(F,) bool: triangles whose closest point to ``centre`` is within ``radius``."""
    import trimesh

    if len(tri) == 0:
        return np.zeros(0, bool)
    c = np.broadcast_to(np.asarray(centre, np.float64).reshape(1, 3), (len(tri), 3))
    closest = trimesh.triangles.closest_point(tri, c)
    return np.linalg.norm(closest - c, axis=1) <= radius


def scene_points_in_ball(tri: np.ndarray, area: np.ndarray, centre, radius: float, n: int, rng,
                         fallback: int = 256) -> np.ndarray:
    """``n`` area-uniform scene-surface points inside the ball (``centre``, ``radius``), world
    frame (rejection sampling over the triangles that reach into the ball). When the ball holds
    no scene surface, the ``fallback`` surface points nearest to the centre are resampled to n."""
    c = np.asarray(centre, np.float64).reshape(3)
    near = triangles_near(tri, c, radius)
    out, have = [], 0
    if near.any():
        t, a = tri[near], area[near]
        for _ in range(40):
            p = sample_triangles(t, a, max(4 * (n - have), 1024), rng)
            p = p[np.linalg.norm(p - c, axis=1) <= radius]
            out.append(p)
            have += len(p)
            if have >= n:
                break
    pts = np.concatenate(out)[:n] if out else np.zeros((0, 3))
    if len(pts) == 0:
        p = sample_triangles(tri, area, 20000, rng)
        if len(p) == 0:
            raise ParameterError("the scene mesh has no area to sample")
        pts = p[np.argsort(np.linalg.norm(p - c, axis=1))[:fallback]]
    if len(pts) < n:
        pts = pts[rng.integers(0, len(pts), n)]
    return pts


def masked_scan(scan_world, radius: float) -> np.ndarray:
    """The scan without points farther than ``radius`` from its centroid (world frame)."""
    s = np.asarray(scan_world, np.float64).reshape(-1, 3)
    s = s[np.isfinite(s).all(1)]
    if len(s) == 0:
        return s
    return s[np.linalg.norm(s - s.mean(0), axis=1) <= radius]


def body_signed_distance(points, vertices, faces) -> np.ndarray:
    """Signed distance of ``points`` (N, 3) to a watertight body mesh (negative inside), metres;
    exact nearest point (igl AABB tree) with the pseudonormal sign."""
    import igl

    s = igl.signed_distance(np.ascontiguousarray(points, np.float64), np.ascontiguousarray(vertices, np.float64),
                            np.ascontiguousarray(faces, np.int64),
                            sign_type=igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)[0]
    return np.asarray(s, np.float64)


def grid_lookup(values: np.ndarray, grid_min: np.ndarray, spacing: np.ndarray, points) -> np.ndarray:
    """Trilinear lookup of a regular (nx, ny, nz) grid (any float dtype; node (0, 0, 0) at
    ``grid_min``, world frame, ``spacing`` metres per axis) at ``points`` (N, 3) -> (N,)
    float64; border-clamped like ``core.geometry.grid.trilinear``."""
    shape = np.array(values.shape)
    u = (np.asarray(points, np.float64).reshape(-1, 3) - grid_min) / spacing
    u = np.clip(u, 0.0, shape - 1)
    i0 = np.minimum(np.floor(u).astype(np.int64), shape - 2)
    f = u - i0
    out = np.zeros(len(u))
    for dx in (0, 1):
        wx = f[:, 0] if dx else 1.0 - f[:, 0]
        for dy in (0, 1):
            wy = f[:, 1] if dy else 1.0 - f[:, 1]
            for dz in (0, 1):
                wz = f[:, 2] if dz else 1.0 - f[:, 2]
                out += wx * wy * wz * values[i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz]
    return out


# -- the cache -----------------------------------------------------------------------------------
def _gt_files(ds, frame_step: int) -> list[tuple[str, str, Path]]:
    out = []
    for rec in ds.recordings():
        names = ds.frames(rec)
        for name in names[::max(1, int(frame_step))]:
            p = ds.root / "ground_truth" / rec / f"{name}.npz"
            if p.is_file():
                out.append((rec, name, p))
    return out


def cache_path_for(roots, cfg: DataConfig, frame_step: int, cache_folder=None) -> tuple[Path, list]:
    """Where the cache of data sets ``roots`` goes, and the per-set frame lists."""
    from ..data.prox import ProxDataset
    from ..paths import cache_dir

    h = hashlib.sha1()
    h.update(json.dumps({"v": CACHE_VERSION, "cfg": cfg.cache_key(), "step": int(frame_step)}, sort_keys=True).encode())
    listing = []
    for root in roots:
        ds = ProxDataset(root)
        files = _gt_files(ds, frame_step)
        listing.append((ds, files))
        h.update(str(Path(root).resolve()).encode())
        for rec, name, p in files:
            st = p.stat()
            h.update(f"{rec}/{name}:{st.st_size}:{st.st_mtime_ns}".encode())
    folder = Path(cache_folder) if cache_folder else cache_dir() / "fznet"
    stem = "_".join(Path(r).resolve().name for r in roots)[:60]
    return folder / f"{stem}-{h.hexdigest()[:16]}.npz", listing


def _body_faces(name: str, n_vertices: int, path: Path) -> np.ndarray:
    from ..body import load_body_model

    try:
        model = load_body_model(name)
    except Exception as e:  # SMPL-X needs user files
        raise InputFileError(path, f"the ground-truth body model '{name}' cannot be loaded for its faces ({e})") from e
    faces = model.faces.detach().cpu().numpy().astype(np.int64)
    if faces.max() + 1 != n_vertices:
        raise InputFileError(path, f"ground truth has {n_vertices} vertices but body model '{name}' has {faces.max() + 1}")
    return faces


def build_cache(roots, cfg: DataConfig | None = None, cache_folder=None, frame_step: int = 1, seed: int = 0,
                progress: bool = True, rebuild: bool = False) -> Path:
    """Precompute the per-frame arrays of every frame with ground truth in the PROX-layout sets
    ``roots`` (one path or a list) into one ``.npz``; returns its path (reused when present)."""
    from ..data.atomic import atomic_write_bytes
    from ..geometry.sdf import cached_scene_sdf
    from ..paths import cache_dir

    roots = [roots] if isinstance(roots, (str, Path)) else list(roots)
    cfg = cfg or DataConfig()
    path, listing = cache_path_for(roots, cfg, frame_step, cache_folder)
    if path.is_file() and not rebuild:
        return path
    total = sum(len(f) for _, f in listing)
    if total == 0:
        raise InputFileError(Path(roots[0]) / "ground_truth", "no frames with ground truth (ground_truth/<rec>/<frame>.npz)")
    rng = np.random.default_rng(seed)
    arr: dict[str, list] = {k: [] for k in ("scene_pts", "scan_pts", "scan_count", "body_verts", "body_surf", "centre",
                                            "frame_rec", "visible_ratio")}
    names: list[str] = []
    types: list[str] = []
    rec_names: list[str] = []
    sdf_vals, sdf_shape, sdf_min, sdf_spacing, floor = [], [], [], [], []
    faces_ref, skipped = None, []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc="fz train: caching frames", unit="frame")
    t0 = time.time()
    for ds, files in listing:
        by_rec: dict[str, list] = {}
        for rec, name, p in files:
            by_rec.setdefault(rec, []).append((name, p))
        for rec, items in by_rec.items():
            scene = ds.load_scene(ds.scene_name(rec))
            tri, area = mesh_triangles(scene.vertices, scene.faces)
            if scene.sdf is not None:
                grid_values, gmin, gmax = scene.sdf.values, scene.sdf.grid_min, scene.sdf.grid_max
            else:
                g = cached_scene_sdf(scene.vertices, scene.faces, cache_dir() / "scene_sdf")
                grid_values, gmin, gmax = g.values, g.grid_min, g.grid_max
            spacing = (np.asarray(gmax) - np.asarray(gmin)) / (np.array(grid_values.shape) - 1)
            rec_frames = []
            for name, p in items:
                gt = ds.ground_truth(rec, name)
                if gt is None or "body25_world" not in gt or "vertices_world" not in gt:
                    skipped.append(f"{rec}/{name}: no body25_world / vertices_world")
                    continue
                frame = ds.load_frame(rec, name, with_color=False)
                scan = masked_scan(frame.scan_world, cfg.scan_radius)
                if len(scan) < cfg.min_scan_points:
                    skipped.append(f"{rec}/{name}: {len(scan)} scan points")
                    if bar:
                        bar.update(1)
                    continue
                verts = np.asarray(gt["vertices_world"], np.float64)
                if faces_ref is None:
                    faces_ref = _body_faces(str(gt.get("body_model", "anny")), len(verts), p)
                elif faces_ref.max() + 1 != len(verts):
                    raise InputFileError(p, "ground-truth bodies of different topologies in one training set")
                c = np.asarray(gt["body25_world"], np.float64)[MID_HIP]
                spts = scene_points_in_ball(tri, area, c, cfg.scene_radius, cfg.scene_cache, rng)
                btri, barea = mesh_triangles(verts, faces_ref)
                bsurf = sample_triangles(btri, barea, cfg.body_cache, rng)
                count = min(len(scan), cfg.scan_cache)
                sel = rng.choice(len(scan), size=count, replace=False)
                scan_fixed = np.zeros((cfg.scan_cache, 3))
                scan_fixed[:count] = scan[sel] - c
                arr["scene_pts"].append((spts - c).astype(np.float32))
                arr["scan_pts"].append(scan_fixed.astype(np.float32))
                arr["scan_count"].append(count)
                arr["body_verts"].append((verts - c).astype(np.float32))
                arr["body_surf"].append((bsurf - c).astype(np.float32))
                arr["centre"].append(c)
                arr["frame_rec"].append(len(rec_names))
                arr["visible_ratio"].append(float(gt.get("visible_ratio", np.nan)))
                names.append(name)
                types.append(str(gt.get("scene_type", "unknown")))
                rec_frames.append(c)
                if bar:
                    bar.update(1)
            if not rec_frames:
                continue
            # the scene SDF, cropped to what this recording's queries can reach
            cs = np.stack(rec_frames)
            reach = np.array([math.sqrt(2.0) + 0.2, math.sqrt(2.0) + 0.2, 1.2])
            lo_i = np.clip(np.floor((cs.min(0) - reach - gmin) / spacing).astype(int), 0, np.array(grid_values.shape) - 1)
            hi_i = np.clip(np.ceil((cs.max(0) + reach - gmin) / spacing).astype(int), 0, np.array(grid_values.shape) - 1)
            crop = grid_values[lo_i[0]:hi_i[0] + 1, lo_i[1]:hi_i[1] + 1, lo_i[2]:hi_i[2] + 1]
            sdf_vals.append(np.clip(crop, -1.0, 1.0).astype(np.float16).reshape(-1))
            sdf_shape.append(crop.shape)
            sdf_min.append(np.asarray(gmin) + lo_i * spacing)
            sdf_spacing.append(spacing)
            v = np.asarray(scene.vertices, np.float64)
            floor.append(float(np.percentile(v[:, 2], 1.0)))   # as ScenePrep.floor_z
            rec_names.append(f"{Path(ds.root).resolve().name}/{rec}")
    if bar:
        bar.close()
    if not names:
        raise InputFileError(Path(roots[0]), "no usable frames (all skipped: " + "; ".join(skipped[:5]) + ")")
    offsets = np.concatenate([[0], np.cumsum([len(s) for s in sdf_vals])]).astype(np.int64)
    meta = {"version": CACHE_VERSION, "roots": [str(Path(r).resolve()) for r in roots], "config": cfg.to_dict(),
            "frame_step": int(frame_step), "seed": int(seed), "skipped": skipped, "seconds": time.time() - t0}
    out = dict(
        scene_pts=np.stack(arr["scene_pts"]), scan_pts=np.stack(arr["scan_pts"]),
        scan_count=np.array(arr["scan_count"], np.int64), body_verts=np.stack(arr["body_verts"]),
        body_surf=np.stack(arr["body_surf"]), body_faces=faces_ref, centre=np.stack(arr["centre"]),
        frame_rec=np.array(arr["frame_rec"], np.int64), visible_ratio=np.array(arr["visible_ratio"], np.float32),
        frame_names=np.array(names), scene_types=np.array(types), rec_names=np.array(rec_names),
        sdf_values=np.concatenate(sdf_vals), sdf_offsets=offsets, sdf_shape=np.array(sdf_shape, np.int64),
        sdf_min=np.array(sdf_min), sdf_spacing=np.array(sdf_spacing), floor_z=np.array(floor),
        meta=np.array(json.dumps(meta)))
    import io

    buf = io.BytesIO()
    np.savez(buf, **out)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())
    log.info("FZNet cache: %d frames (%d skipped) -> %s", len(names), len(skipped), path)
    return path


class FZNetData:
    """The cached frames in memory, and sample drawing.

    Attributes (N frames): ``frame_names``, ``rec_names`` (per recording, '<set>/<rec>'),
    ``frame_rec`` (N,) recording index, ``scene_types``, ``visible_ratio``, ``centre`` (N, 3) world.
    """

    KEYS = ("scene_pts", "scan_pts", "scan_count", "body_verts", "body_surf", "body_faces", "centre", "frame_rec",
            "visible_ratio", "frame_names", "scene_types", "rec_names", "sdf_values", "sdf_offsets", "sdf_shape",
            "sdf_min", "sdf_spacing", "floor_z", "meta")

    # the arrays of the cache file, one attribute per key of KEYS (set by ``__init__``)
    scene_pts: np.ndarray
    scan_pts: np.ndarray
    scan_count: np.ndarray
    body_verts: np.ndarray
    body_surf: np.ndarray
    body_faces: np.ndarray
    centre: np.ndarray
    frame_rec: np.ndarray
    visible_ratio: np.ndarray
    frame_names: np.ndarray
    scene_types: np.ndarray
    rec_names: np.ndarray
    sdf_values: np.ndarray
    sdf_offsets: np.ndarray
    sdf_shape: np.ndarray
    sdf_min: np.ndarray
    sdf_spacing: np.ndarray
    floor_z: np.ndarray
    meta: dict   # the JSON header, decoded by ``__init__``

    def __init__(self, path, cfg: DataConfig | None = None):
        self.path = Path(path)
        try:
            with np.load(self.path, allow_pickle=False) as z:
                missing = [k for k in self.KEYS if k not in z.files]
                if missing:
                    raise InputFileError(self.path, f"not an FZNet cache (missing {', '.join(missing)})")
                for k in self.KEYS:
                    setattr(self, k, z[k])
        except (OSError, ValueError, EOFError) as e:
            raise InputFileError(self.path, f"cannot read the FZNet cache ({e})") from e
        self.meta = json.loads(str(self.meta))
        self.cfg = cfg or DataConfig.from_dict(self.meta["config"])
        self._grids: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self.frame_names)

    def recording(self, i: int) -> str:
        return str(self.rec_names[self.frame_rec[i]])

    def split(self, holdout: float = 0.2, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(train, held-out) frame indices: a seeded random ``holdout`` share of the RECORDINGS
        (at least one) is held out, so no held-out frame shares a recording with training."""
        recs = np.unique(self.frame_rec)
        rng = np.random.default_rng(seed)
        n_val = max(1, int(round(holdout * len(recs)))) if len(recs) > 1 and holdout > 0 else 0
        val_recs = set(rng.permutation(recs)[:n_val].tolist())
        is_val = np.array([r in val_recs for r in self.frame_rec])
        return np.flatnonzero(~is_val), np.flatnonzero(is_val)

    def grid(self, rec: int):
        if rec not in self._grids:
            a, b = self.sdf_offsets[rec], self.sdf_offsets[rec + 1]
            self._grids[rec] = (self.sdf_values[a:b].reshape(self.sdf_shape[rec]), self.sdf_min[rec], self.sdf_spacing[rec])
        return self._grids[rec]

    def targets(self, i: int, q_local: np.ndarray) -> np.ndarray:
        """(Q, 2) float32 [body signed distance, scene signed distance] at ``q_local`` (Q, 3),
        coordinates relative to frame i's true pelvis, world axes."""
        body = body_signed_distance(q_local, self.body_verts[i], self.body_faces)
        vals, gmin, sp = self.grid(int(self.frame_rec[i]))
        scene = grid_lookup(vals, gmin, sp, q_local + self.centre[i])
        return np.stack([body, scene], axis=1).astype(np.float32)

    def draw(self, i: int, rng, n_scene: int, n_body: int, n_queries: int | None = None, augment: bool = True):
        """One sample of frame ``i``: (scene (Ns, 3), body (Nb, 3), queries (Q, 3), targets (Q, 2)),
        float32, in the network frame (centred on the pelvis + jitter, rotated about z)."""
        cfg = self.cfg
        nq = int(n_queries or cfg.queries)
        delta = rng.normal(0.0, cfg.jitter, 3) if augment and cfg.jitter > 0 else np.zeros(3)
        R = rot_z(rng.uniform(-math.pi, math.pi)) if augment and cfg.rotate else np.eye(3)
        scene = self.scene_pts[i][rng.integers(0, self.scene_pts.shape[1], n_scene)] - delta
        count = int(self.scan_count[i])
        body = self.scan_pts[i][rng.integers(0, count, n_body)] - delta
        n_uni = int(round(cfg.uniform_fraction * nq))
        n_wide = int(round(cfg.wide_fraction * nq)) if cfg.wide_sigma > 0 else 0
        n_near = nq - n_uni - n_wide
        groups = []
        if n_wide:
            src = self.body_surf[i]
            groups.append(src[rng.integers(0, len(src), n_wide)] + rng.normal(0.0, cfg.wide_sigma, (n_wide, 3)))
        per = np.diff(np.linspace(0, n_near, 2 * len(cfg.sigmas) + 1).round().astype(int))
        k = 0
        for src in (self.body_surf[i], self.scene_pts[i]):
            for s in cfg.sigmas:
                m = int(per[k])
                k += 1
                groups.append(src[rng.integers(0, len(src), m)] + rng.normal(0.0, s, (m, 3)))
        near_local = np.concatenate(groups) - delta          # relative to the (jittered) centre
        uni_net = rng.uniform(-1.0, 1.0, (n_uni, 3))
        q_net = np.concatenate([near_local @ R.T, uni_net])
        q_local = q_net @ R                                  # back to world axes
        tgt = self.targets(i, q_local + delta)
        f32 = np.float32
        return ((scene @ R.T).astype(f32), (body @ R.T).astype(f32), q_net.astype(f32), tgt)

    def batch(self, idx, rng, n_scene: int, n_body: int, n_queries: int | None = None, augment: bool = True):
        """Stacked torch tensors (scene, body, queries, targets) of frames ``idx``."""
        import torch

        parts = [self.draw(int(i), rng, n_scene, n_body, n_queries, augment) for i in idx]
        return tuple(torch.from_numpy(np.stack([p[j] for p in parts])) for j in range(4))


__all__ = ["DataConfig", "FZNetData", "build_cache", "cache_path_for", "scene_points_in_ball", "masked_scan",
           "mesh_triangles", "sample_triangles", "body_signed_distance", "grid_lookup", "rot_z"]
