"""``core.fit.scan_clean``: each test drops the points it is for and keeps the body's, on a
scene with known geometry (a floor slab and a room box, camera 2.6 m in front of the origin)."""
import numpy as np
import pytest

from core.fit.config_schema import ScanCleanConfig
from core.fit.scan_clean import clean_scan
from core.geometry.raycast import RayCaster
from core.synth import tiny_scenes as S


@pytest.fixture(scope="module")
def scene():
    """(camera, a ray caster over a floor slab and the four walls of a 7 x 7 m room, its
    (lo, hi) corners)."""

    cam = S.default_camera()
    floor = S.simple_scene(table=False)
    walls = [S.box_mesh(c, s) for c, s in (([0, 3.55, 1.5], [7, 0.1, 3]), ([0, -3.55, 1.5], [7, 0.1, 3]),
                                           ([3.55, 0, 1.5], [0.1, 7, 3]), ([-3.55, 0, 1.5], [0.1, 7, 3]))]
    v, f = [floor.vertices], [floor.faces]
    n = len(floor.vertices)
    for wv, wf in walls:
        v.append(wv)
        f.append(wf + n)
        n += len(wv)
    v, f = np.concatenate(v), np.concatenate(f)
    return cam, RayCaster(v, f), (v.min(0), v.max(0))


def _body_points(rng, n=20000):
    """A dense 0.4 x 0.3 x 1.6 m box surface standing at the origin (a stand-in body)."""
    c = np.array([0.0, 0.0, 0.9])
    half = np.array([0.2, 0.15, 0.8])
    p = rng.uniform(-1, 1, (n, 3))
    axis = rng.integers(0, 3, n)
    p[np.arange(n), axis] = np.sign(p[np.arange(n), axis])
    return c + p * half


def _keypoints(cam, pts):
    """(25, 3) keypoints spread over the box's 2D extent (confidence 0.9)."""
    uv, _ = cam.project_cam_np(cam.to_cam_np(pts))
    lo, hi = uv.min(0), uv.max(0)
    kp = np.zeros((25, 3))
    kp[:, :2] = lo + np.random.default_rng(1).uniform(0, 1, (25, 2)) * (hi - lo)
    kp[:, 2] = 0.9
    return kp


def test_scene_points_flying_pixels_and_strays_are_dropped_and_the_body_kept(scene):
    cam, caster, (lo, hi) = scene
    rng = np.random.default_rng(0)
    body = _body_points(rng)
    # floor points around the feet (on the scene's surface, with 5 mm noise)
    floor = np.c_[rng.uniform(-0.5, 0.5, (300, 2)), rng.normal(0.0, 0.005, 300)]
    # points on the room box's far wall, behind the body along the camera's rays
    wall_y = 3.5   # the inner face of the far wall
    wall = np.c_[rng.uniform(-0.3, 0.3, 200), np.full(200, wall_y), rng.uniform(0.5, 1.5, 200)]
    # flying pixels: isolated points strung between the body and the wall
    t = rng.uniform(0.2, 0.8, 40)[:, None]
    fly = (1 - t) * body[:40] + t * wall[:40]
    # a stray cluster beside the body, outside its 2D extent
    stray = np.array([1.5, 0.0, 1.0]) + rng.normal(0, 0.02, (100, 3))
    kp = _keypoints(cam, body)
    pts = np.concatenate([body, floor, wall, fly, stray])
    dropped: dict = {}
    kept, rep = clean_scan(pts, cam, caster, kp, ScanCleanConfig(), dropped=dropped)
    from scipy.spatial import cKDTree

    from_body = cKDTree(body).query(kept)[0] < 1e-9
    assert from_body.mean() > 0.99               # what is left is the body
    assert from_body.sum() > 0.95 * len(body)    # and almost all of it
    assert rep["total"] == len(pts) and rep["kept"] == len(kept)
    assert rep["scene"] >= 0.9 * (len(floor) + len(wall))
    assert rep["flying"] >= 30 and rep["off_body"] >= 90
    assert rep["scene"] + rep["flying"] + rep["off_body"] + rep["far"] == len(pts) - len(kept)
    assert not rep["fallback"]
    # what each test dropped comes back by test: the stray cluster is what the keypoint box dropped
    assert {k: len(v) for k, v in dropped.items()} == {k: rep[k] for k in dropped} and "off_body" in dropped
    assert (cKDTree(stray).query(dropped["off_body"])[0] < 1e-9).mean() > 0.9


def test_switched_off_too_few_left_or_a_small_body(scene):
    cam, caster, _ = scene
    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(-0.5, 0.5, (300, 2)), np.zeros(300)]
    kept, rep = clean_scan(floor, cam, caster, None, ScanCleanConfig(use=False))
    assert len(kept) == len(floor) and rep["kept"] == len(floor)
    # a scan the scene explains but for a few flying pixels (a mask's edge on the furniture):
    # it is not the person, and the frame goes without depth
    fly = np.array([0.0, 0.5, 1.0]) + rng.normal(0, 0.2, (8, 3))
    kept, rep = clean_scan(np.concatenate([floor, fly]), cam, caster, None, ScanCleanConfig())
    assert rep["too_few"] and len(kept) == 0 and rep["kept"] == 0 and rep["scene"] == len(floor)
    # a small visible body part (40 points) that the heuristic tests would thin below min_kept:
    # those tests are undone, the scene test is not
    hand = np.array([0.0, 0.0, 1.0]) + rng.normal(0, 0.01, (40, 3))
    box = np.array([[300.0, 300.0, 0.9]] * 4 + [[310.0, 310.0, 0.9]])   # keypoints far from the hand
    kp = np.zeros((25, 3))
    kp[:5] = box
    dropped = {}
    kept, rep = clean_scan(np.concatenate([floor, hand]), cam, caster, kp, ScanCleanConfig(), dropped=dropped)
    assert rep["fallback"] and not rep["too_few"] and rep["off_body"] == 0
    assert set(dropped) == {"scene"}   # the undone tests dropped nothing in the end
    assert len(kept) == len(hand) and rep["scene"] == len(floor)
    nan = np.full((5, 3), np.nan)
    kept, rep = clean_scan(np.concatenate([floor, nan]), cam, caster, None, ScanCleanConfig(scene=False))
    assert rep["total"] == len(floor) and np.isfinite(kept).all()


def test_the_scene_margin_follows_the_depth_noise(scene):
    """A point 2 cm in front of the far wall is kept when the depth noise there is small and
    dropped as scene when it is large."""
    cam, caster, (lo, hi) = scene
    p = np.array([[0.0, 3.5 - 0.02, 1.1]])
    quiet = ScanCleanConfig(flying=False, off_body=False, far=False, min_kept=0, min_points=0, noise_a=0.001,
                            noise_b=0.0)
    noisy = ScanCleanConfig(flying=False, off_body=False, far=False, min_kept=0, min_points=0, noise_a=0.02,
                            noise_b=0.0)
    assert clean_scan(p, cam, caster, None, quiet)[1]["scene"] == 0
    assert clean_scan(p, cam, caster, None, noisy)[1]["scene"] == 1


def test_scan_scale_follows_the_depth_noise():
    """``energy.scan_scale``: s2m_noise_sigmas depth-noise sigmas at the cleaned scan's median
    camera depth (sigma(z) = a + b (z - 0.4)^2), clamped below; the fixed scale when off."""
    from core.fit.config import load_config
    from core.fit.energy import scan_scale

    cam = S.default_camera(distance=3.0)  # looks along +y from y = -3: camera depth = y + 3
    pts = np.zeros((5, 3))
    pts[:, 1] = [-0.5, -0.2, 0.0, 0.3, 0.6]  # depths 2.5 .. 3.6 m, median 3.0
    pts[:, 2] = 1.1
    cfg = load_config("fz-tsv", ["terms.s2m_noise_sigmas=7", "terms.s2m_sigma_min=0.01"])
    a, b = cfg.scan_clean.noise_a, cfg.scan_clean.noise_b
    assert scan_scale(pts, cam, cfg) == pytest.approx(7 * (a + b * (3.0 - 0.4) ** 2), rel=1e-6)
    near = pts.copy()
    near[:, 1] = -2.5  # 0.5 m away: 7 sigmas are 0.9 cm, under the 2 cm floor
    assert scan_scale(near, cam, load_config("fz-tsv", ["terms.s2m_noise_sigmas=7", "terms.s2m_sigma_min=0.02"])) == 0.02
    fixed = load_config("fz-tsv", ["terms.s2m_noise_sigmas=0", "terms.s2m_sigma=0.2"])
    assert scan_scale(pts, cam, fixed) == 0.2 and scan_scale(np.zeros((0, 3)), cam, cfg) == cfg.terms.s2m_sigma
