"""Truncated shadow volume (TSV, docs/method.md, section B): the space just behind the scanned body
surface, seen from the camera, that the body must occupy.

For each (subsampled) scan point p, with camera centre c (both world frame, metres), a ray starts at
p with direction (p - c) / |p - c|; its length is L = min(first scene hit distance, max_len), and it
is sampled at d = 0, step, 2 step, ... while d < L (the scan point itself included). The scene used
for casting is the scene mesh plus a room box (four walls and a ceiling, no floor) around the scene,
the scan and the camera, so rays normally always hit something; rays that still miss are dropped.
Computed once per frame; its mean initialises the body translation.
"""
from __future__ import annotations

import numpy as np

from ..errors import FitError, ParameterError
from ..geometry.raycast import RayCaster, room_box

# k * step < L is tested as k < L / step - _COUNT_TOL, so a length that is a multiple of the step up
# to floating-point error (0.05 / 0.01 = 5.000000000000001) does not gain a sample at d = L.
_COUNT_TOL = 1e-6


def _rng(rng) -> np.random.Generator:
    if rng is None:
        return np.random.default_rng(0)
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(rng)


def tsv_raycaster(scene_vertices, scene_faces, extra_points=None, margin: float = 0.5) -> RayCaster:
    """RayCaster over the scene mesh (world frame, may be None / empty) plus the room box around
    the scene vertices and ``extra_points`` (M, 3) (e.g. the scan and the camera centre), grown by
    ``margin`` metres. Build once per scene (and camera) and pass it to
    ``truncated_shadow_volume(raycaster=...)`` to reuse it across frames."""
    sv = np.zeros((0, 3)) if scene_vertices is None else np.asarray(scene_vertices, np.float64)
    sf = np.zeros((0, 3), np.int64) if scene_faces is None else np.asarray(scene_faces, np.int64)
    sv = sv.reshape(-1, 3)
    sf = sf.reshape(-1, 3)
    if len(sf) == 0:
        sv = sv[:0]
    bound = sv if extra_points is None else np.concatenate(
        [sv, np.asarray(extra_points, np.float64).reshape(-1, 3)])
    if len(bound) == 0:
        raise ParameterError("tsv_raycaster: no scene vertices and no extra points to bound")
    bv, bf = room_box(bound, margin)
    return RayCaster(np.concatenate([sv, bv]), np.concatenate([sf, bf + len(sv)]))


def sample_rays(origins, dirs, lengths, step: float = 0.01, max_len: float = 0.1):
    """Points along rays: origins (N, 3), unit dirs (N, 3), lengths (N,) metres (inf/nan: none).

    Samples d = k * step for k = 0, 1, ... while d < min(length, max_len) (robust to rounding).
    Returns (points (K, 3) float64 grouped by ray in order, counts (N,) int64 samples per ray).
    """
    o = np.asarray(origins, np.float64).reshape(-1, 3)
    d = np.asarray(dirs, np.float64).reshape(-1, 3)
    L = np.asarray(lengths, np.float64).reshape(-1)
    if not (len(o) == len(d) == len(L)):
        raise ParameterError(f"sample_rays: {len(o)} origins, {len(d)} dirs, {len(L)} lengths")
    if not step > 0 or not max_len >= 0:
        raise ParameterError(f"sample_rays: need step > 0 and max_len >= 0, got {step}, {max_len}")
    finite = np.isfinite(L)
    L = np.where(finite, np.minimum(np.maximum(L, 0.0), max_len), 0.0)
    counts = np.where(finite, np.ceil(L / step - _COUNT_TOL), 0).astype(np.int64)
    counts = np.maximum(counts, 0)
    kmax = int(counts.max()) if len(counts) else 0
    k = np.arange(kmax)
    mask = k[None, :] < counts[:, None]                                 # (N, kmax)
    pts = o[:, None, :] + d[:, None, :] * (k * step)[None, :, None]    # (N, kmax, 3)
    return pts[mask], counts


def truncated_shadow_volume(scan_world, camera_center_world, scene_vertices, scene_faces,
                            n_points: int = 1024, max_len: float = 0.1, step: float = 0.01,
                            rng=None, raycaster: RayCaster | None = None,
                            room_margin: float = 0.5, return_rays: bool = False):
    """The truncated shadow volume of a scan.

    scan_world: (N, 3) scanned body points, world frame, metres.
    camera_center_world: (3,) camera centre, world frame (cam2world applied to the origin).
    scene_vertices (V, 3), scene_faces (F, 3): scene mesh, world frame; None / empty for none.
    n_points: scan points used (random subset without replacement, all when N <= n_points).
    max_len, step: metres. rng: None (seed 0), an int seed or a numpy Generator.
    raycaster: a prebuilt ``tsv_raycaster`` (then the scene arguments are ignored).
    Returns (K, 3) float32 TSV points, world frame; with ``return_rays`` also a dict with
    "scan_index" (n,) rows of scan_world used, "lengths" (n,) L per ray (inf if missed),
    "counts" (n,) samples per ray.
    Raises FitError when the scan is empty or no ray hits anything.
    """
    scan = np.asarray(scan_world, np.float64)
    if scan.ndim != 2 or scan.shape[1] != 3:
        raise ParameterError(f"truncated_shadow_volume: scan must be (N, 3), got {scan.shape}")
    cam = np.asarray(camera_center_world, np.float64).reshape(-1)
    if cam.shape != (3,):
        raise ParameterError(
            f"truncated_shadow_volume: camera centre must be (3,), got {cam.shape}")
    finite = np.isfinite(scan).all(1)
    rows = np.flatnonzero(finite)
    if len(rows) == 0:
        raise FitError("truncated shadow volume: the scan has no (finite) points")
    if len(rows) > n_points:
        rows = np.sort(_rng(rng).choice(rows, size=int(n_points), replace=False))
    p = scan[rows]
    v = p - cam
    dist = np.linalg.norm(v, axis=1)
    keep = dist > 0
    rows, p, v, dist = rows[keep], p[keep], v[keep], dist[keep]
    dirs = v / dist[:, None]
    if raycaster is None:
        raycaster = tsv_raycaster(scene_vertices, scene_faces,
                                  extra_points=np.concatenate([p, cam[None]]), margin=room_margin)
    lengths = raycaster.first_hit_distance(p, dirs)
    pts, counts = sample_rays(p, dirs, lengths, step=step, max_len=max_len)
    if not np.isfinite(lengths).any():
        raise FitError("truncated shadow volume: no ray from the scan hit the scene or room box")
    if return_rays:
        return pts.astype(np.float32), {"scan_index": rows, "lengths": lengths, "counts": counts}
    return pts.astype(np.float32)
