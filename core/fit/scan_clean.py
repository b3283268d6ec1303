"""Cleaning a frame's body scan before the fit (docs/method.md, section D: the scan).

The scan is the depth pixels inside the person mask, turned into world points. Real masks are a
few pixels too wide or too narrow, the depth-to-colour mapping smears silhouettes, and depth
sensors return "flying pixels" (mixtures of foreground and background) at depth edges; all of
them put scene and background points into the scan, and the depth terms then pull the body onto
them. Four tests, in this order, each on the points the previous ones kept:

1. **scene**: a point the known scene explains: along its camera ray it lies on or behind the
   first surface of the scene mesh (not the fit's room box, whose walls are a guess) less a margin of a few depth-noise sigmas
   (``sigma(z) = noise_a + noise_b (z - 0.4)^2`` metres, the axial noise model of Nguyen, Izadi
   and Lovell 2012 for Kinect-like sensors).
2. **flying**: an isolated point: fewer neighbours within ``flying_radius`` than
   ``flying_fraction`` times the median count over the scan (flying pixels spread along rays
   between surfaces; a body surface is dense).
3. **off_body**: outside the 2D extent of the confident keypoints, grown by ``bbox_margin``
   of its size (and at least ``bbox_min_px`` pixels), when at least ``bbox_min_keypoints``
   keypoints are confident.
4. **far**: farther than ``max_extent`` metres from the median of what is left (no body part is
   that far from the body's middle).

``clean_scan`` returns the kept points and a report of the counts (written to the frame's metrics
JSON). When the tests would keep fewer than ``min_kept`` points of a scan that had more, the
heuristic tests (2-4) are undone and the report says so (``fallback``): they must not turn a
hard frame into a frame without depth. The scene test is never undone: the scene explains
those points. When fewer than ``min_points`` are left after it, what is left is not a visible
body part (on the evaluation sets, such scans were a mask's edge on the furniture and flying
pixels, none on the person) and the scan is dropped (``too_few``): the frame is fitted without
depth.
"""
from __future__ import annotations

import numpy as np

from .config_schema import ScanCleanConfig

TESTS = ("scene", "flying", "off_body", "far")


def noise_sigma(depth_m: np.ndarray, cfg: ScanCleanConfig) -> np.ndarray:
    """(N,) metres: the axial depth noise at camera depths ``depth_m`` (N,) metres."""
    z = np.asarray(depth_m, np.float64)
    return cfg.noise_a + cfg.noise_b * (z - 0.4) ** 2


def scene_explained(points: np.ndarray, camera, raycaster, cfg: ScanCleanConfig) -> np.ndarray:
    """(N,) bool: points (N, 3) world frame on or behind the scene's first surface along their
    ray from the camera (less ``scene_sigmas`` noise sigmas, at least ``scene_min_margin`` m)."""
    c = camera.center_world
    d = points - c
    dist = np.linalg.norm(d, axis=1)
    hit = raycaster.first_hit_distance(np.broadcast_to(c, points.shape), d / np.maximum(dist, 1e-9)[:, None])
    z = camera.to_cam_np(points)[:, 2]
    margin = np.maximum(cfg.scene_sigmas * noise_sigma(z, cfg), cfg.scene_min_margin)
    return dist >= hit - margin


def isolated(points: np.ndarray, cfg: ScanCleanConfig) -> np.ndarray:
    """(N,) bool: points (N, 3) with fewer neighbours within ``flying_radius`` than
    ``flying_fraction`` of the median neighbour count."""
    from scipy.spatial import cKDTree

    if len(points) < 8:
        return np.zeros(len(points), bool)
    counts = cKDTree(points).query_ball_point(points, cfg.flying_radius, return_length=True)
    return counts < cfg.flying_fraction * float(np.median(counts))


def outside_keypoint_box(points: np.ndarray, camera, keypoints, cfg: ScanCleanConfig) -> np.ndarray:
    """(N,) bool: points (N, 3) world frame projecting outside the grown 2D box of the confident
    ``keypoints`` ((25, 3) pixels + confidence, or None: nothing is outside)."""
    if keypoints is None:
        return np.zeros(len(points), bool)
    kp = np.asarray(keypoints, np.float64)
    ok = kp[:, 2] >= cfg.bbox_min_conf
    if ok.sum() < cfg.bbox_min_keypoints:
        return np.zeros(len(points), bool)
    lo, hi = kp[ok, :2].min(0), kp[ok, :2].max(0)
    grow = np.maximum(cfg.bbox_margin * (hi - lo).max(), cfg.bbox_min_px)
    uv, z = camera.project_cam_np(camera.to_cam_np(points))
    inside = (uv >= lo - grow).all(1) & (uv <= hi + grow).all(1) & (z > 0)
    return ~inside


def far_from_middle(points: np.ndarray, cfg: ScanCleanConfig) -> np.ndarray:
    """(N,) bool: points (N, 3) farther than ``max_extent`` m from the points' median."""
    if len(points) == 0:
        return np.zeros(0, bool)
    return np.linalg.norm(points - np.median(points, axis=0), axis=1) > cfg.max_extent


def clean_scan(points: np.ndarray, camera, raycaster, keypoints, cfg: ScanCleanConfig,
               dropped: dict | None = None) -> tuple[np.ndarray, dict]:
    """Cleaned scan and report.

    points: (N, 3) world frame, metres (non-finite rows are dropped first). camera: the frame's
    ``Camera``. raycaster: a ``RayCaster`` over the scene mesh (``ScenePrep.mesh_raycaster``;
    None: no scene test). keypoints: (25, 3)
    or None. Returns ((M, 3) float64 kept points, report) with report = {'total', one count
    per test in ``TESTS`` (points that test dropped), 'kept', 'fallback', 'too_few'}.
    dropped: a dict that receives, per test that dropped points, those points ((K, 3) float64
    world); a test undone by the fallback leaves nothing there.
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(1)]
    report: dict = {"total": int(len(p)), **{t: 0 for t in TESTS}, "kept": int(len(p)), "fallback": False,
                    "too_few": False}
    if not cfg.use or len(p) == 0:
        return p, report
    kept = p
    after_scene = p
    tests = {
        "scene": (lambda q: scene_explained(q, camera, raycaster, cfg)) if raycaster is not None and cfg.scene else None,
        "flying": (lambda q: isolated(q, cfg)) if cfg.flying else None,
        "off_body": (lambda q: outside_keypoint_box(q, camera, keypoints, cfg)) if cfg.off_body else None,
        "far": (lambda q: far_from_middle(q, cfg)) if cfg.far else None,
    }
    for name in TESTS:
        test = tests[name]
        if test is None or len(kept) == 0:
            continue
        drop = test(kept)
        report[name] = int(drop.sum())
        if dropped is not None and drop.any():
            dropped[name] = kept[drop]
        kept = kept[~drop]
        if name == "scene":
            after_scene = kept
    if len(after_scene) < cfg.min_points:
        report.update(kept=0, too_few=True)
        return p[:0], report
    if len(kept) < min(cfg.min_kept, len(after_scene)):
        report.update({t: 0 for t in TESTS if t != "scene"}, fallback=True)
        kept = after_scene
        if dropped is not None:
            for t in TESTS[1:]:
                dropped.pop(t, None)
    report["kept"] = int(len(kept))
    return kept, report
