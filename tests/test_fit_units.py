"""Known-answer unit tests of the fitting engine's pieces: camera, config, terms, free zone,
optimiser guard (no full fits here; see test_fit_frame.py)."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from core.fit import terms as T
from core.fit.camera import Camera
from core.fit.config_schema import FreeZoneConfig
from core.fit.optimizer import run_stage
from core.freezone.geometric import FreeZone, GeometricFreeZone, depth_map
from core.geometry.nearest import NearestIndex, distance_field
from core.geometry.sdf import compute_scene_sdf


def _cam():
    c2w = np.eye(4)
    c2w[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    c2w[:3, 3] = [0.5, -2.0, 1.2]
    return Camera(1000.0, 1001.0, 960.0, 540.0, 1920, 1080, c2w)


# -- camera ------------------------------------------------------------------------------------
def test_camera_projection_and_inverse():
    cam = _cam()
    p_cam = torch.tensor([[0.1, -0.2, 2.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    p_world = torch.as_tensor(cam.to_world_np(p_cam.numpy()))
    np.testing.assert_allclose(cam.to_cam(p_world).numpy(), p_cam.numpy(), atol=1e-12)
    uv = cam.project(p_world).numpy()
    np.testing.assert_allclose(uv[0], [960 + 1000 * 0.05, 540 - 1001 * 0.1], atol=1e-9)
    np.testing.assert_allclose(uv[1], [960, 540], atol=1e-9)
    np.testing.assert_allclose(cam.center_world, [0.5, -2.0, 1.2])
    x = p_world.clone().requires_grad_(True)
    cam.project(x).sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


def test_camera_from_calibration_reads_colour_intrinsics():
    import tempfile
    from pathlib import Path

    from core.data.calibration import load_calibration
    from tests import prox_fixtures as F

    with tempfile.TemporaryDirectory() as d:
        F.write_base(Path(d))
        cam = Camera.from_calibration(load_calibration(Path(d) / "calibration"), F.CAM2WORLD)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (1060.0, 1058.0, 958.0, 541.0)
    assert Camera.prox_default(np.eye(4)).fx == pytest.approx(1060.53)


# -- terms -------------------------------------------------------------------------------------
def test_geman_mcclure():
    r2 = torch.tensor([0.0, 1e-6, 1e6])
    g = T.gm(r2, 0.1)
    assert g[0] == 0 and g[1] == pytest.approx(1e-6, rel=1e-3) and g[2] == pytest.approx(0.01, rel=1e-6)


def _box_sdf():
    import trimesh

    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    return compute_scene_sdf(box.vertices, box.faces, dim=48, padding=0.3)


def test_penetration_zero_outside_positive_inside_a_box():
    sdf = _box_sdf()
    outside = torch.tensor([[0.8, 0.0, 0.0], [0.0, -0.7, 0.2], [0.0, 0.0, 0.75]])
    inside = torch.tensor([[0.0, 0.0, 0.0], [0.3, 0.1, 0.0]])
    assert float(T.sdf_penetration(outside, sdf.lookup)) == 0.0
    pen = float(T.sdf_penetration(inside, sdf.lookup))
    assert pen == pytest.approx((0.5 + 0.2) / 2, abs=0.03)  # mean depth below the surface
    x = inside.clone().requires_grad_(True)
    T.sdf_penetration(x, sdf.lookup).backward()
    assert x.grad[1, 0] < 0  # pushing +x (towards the nearest face) lowers it


def test_free_zone_term_zero_inside_positive_outside():
    g = np.stack(np.meshgrid(*[np.linspace(-0.2, 0.2, 9)] * 3, indexing="ij"), -1).reshape(-1, 3)
    fz = FreeZone(points=g.astype(np.float32), field=distance_field(g, [-1, -1, -1], [1, 1, 1], 41))
    inside = torch.tensor([[0.0, 0.0, 0.0], [0.1, -0.15, 0.05]])
    assert float(T.free_zone(inside, fz)) == pytest.approx(0.0, abs=1e-6)
    out = torch.tensor([[0.6, 0.0, 0.0]], requires_grad=True)
    val = T.free_zone(out, fz, sigma=0.5)
    assert float(val.detach()) == pytest.approx(T.gm(torch.tensor(0.4 ** 2), 0.5).item(), rel=0.05)
    val.backward()
    assert out.grad[0, 0] > 0  # moving towards the zone lowers it
    empty = FreeZone(points=np.zeros((0, 3), np.float32), field=None)
    assert float(T.free_zone(inside, empty)) == 0.0


def test_keypoint_and_tsv_terms_vanish_at_the_truth():
    kp = torch.tensor(np.c_[np.random.default_rng(0).uniform(0, 1000, (25, 2)), np.ones(25)], dtype=torch.float32)
    w = T.keypoint_weights()
    assert w[[1, 8, 9, 12]].sum() == 0 and w.sum() == 21
    assert float(T.keypoints_2d(kp[:, :2], kp, w)) == 0.0
    shifted = kp[:, :2] + torch.tensor([3.0, 4.0])
    assert float(T.keypoints_2d(shifted, kp, w)) == pytest.approx(21 / 25 * T.gm(torch.tensor(25.0), 100.0).item(), rel=1e-5)
    pts = torch.rand(50, 3)
    sv, ms = T.tsv_to_body(pts, pts.clone(), 0.1), T.body_to_tsv(pts, pts.clone(), 0.1)
    assert float(sv) == 0.0 and float(ms) == 0.0
    far = pts + torch.tensor([0.0, 0.0, 5.0])
    sv, ms = T.tsv_to_body(far, pts, 0.1), T.body_to_tsv(far, pts, 0.1)
    assert float(sv) == pytest.approx(0.01, rel=1e-2) and float(ms) == pytest.approx(0.01, rel=1e-2)


def test_contact_term_zero_on_contact_and_filters_normals():
    class Prep:
        pass

    prep = Prep()
    sv = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], np.float32)
    sn = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]], np.float32)
    prep.nearest = NearestIndex(sv)
    prep.normals_t = lambda dtype=torch.float32: torch.as_tensor(sn, dtype=dtype)
    v = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.1]])
    down = torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    side = torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    val = float(T.contact(v, down, prep, sigma=0.05))
    assert val == pytest.approx(0.5 * 0.01 / (0.01 + 0.0025), rel=1e-4)
    assert float(T.contact(v, side, prep)) == 0.0  # normals 90 degrees apart: no pair


# -- free zone provider ----------------------------------------------------------------------------
def test_geometric_free_zone_excludes_furniture_floor_and_seen_empty_space():

    from core.data.types import Frame, Scene
    from core.fit.scene_prep import prepare_scene
    from core.synth.tiny_scenes import box_mesh, default_camera

    cam = default_camera()
    fv, ff = box_mesh([0, 0, -0.05], [6, 6, 0.1])
    tv, tf = box_mesh([0.5, 0.0, 0.5], [0.4, 0.4, 1.0])  # a pillar right of the origin
    scene = Scene("Unit", np.concatenate([fv, tv]).astype(np.float32), np.concatenate([ff, tf + 8]),
                  cam.cam2world, None, None)
    prep = prepare_scene(scene, camera=cam, sdf_dim=48, cache_dir=None, use_cache=False)
    # a flat "scan" 0.6 m wide at y = 0 (facing the camera), z in [0.7, 1.3]
    u = np.linspace(-0.3, 0.3, 31)
    zz = np.linspace(0.7, 1.3, 31)
    X, Z = np.meshgrid(u, zz)
    scan_w = np.c_[X.ravel(), np.zeros(X.size), Z.ravel()].astype(np.float32)
    frame = Frame("Unit_00000_01", "f", 0, None, np.zeros((424, 512), np.float32), np.zeros((1080, 1920), bool),
                  None, None, None, None, None, cam.to_cam_np(scan_w).astype(np.float32),
                  np.ones_like(scan_w), scan_w, [], "Unit", cam.cam2world)
    fz = GeometricFreeZone(dim=40, reach=0.6).compute(np.array([0.0, 0.0, 1.0]), frame, prep, None)
    assert fz.info["points"] > 0
    d = lambda p: float(fz.distance(torch.tensor([p], dtype=torch.float32))[0])  # noqa: E731
    assert d([0.0, 0.1, 1.0]) < 0.06            # behind the scan: free
    assert d([0.0, -0.3, 1.0]) > 0.12           # in front of the scan, seen empty
    assert d([0.5, 0.0, 0.6]) > 0.1             # inside the pillar
    assert d([0.2, 0.2, 0.01]) > 0.0            # below floor + margin
    zb = depth_map(frame.scan_cam.astype(np.float64), cam, 8)
    assert np.isfinite(zb).sum() > 0 and np.nanmin(zb) == pytest.approx(2.6, abs=0.05)


# -- optimiser ---------------------------------------------------------------------------------
def test_run_stage_converges_on_a_quadratic():
    x = torch.tensor([3.0, -2.0])
    rep = run_stage([x], lambda: ((x - torch.tensor([1.0, 1.0])) ** 2).sum(), max_outer=5, max_iter=20)
    np.testing.assert_allclose(x.detach().numpy(), [1.0, 1.0], atol=1e-4)
    assert rep.stopped in ("converged", "max_outer") and rep.losses[-1] < 1e-8


@pytest.mark.parametrize("poison", [float("nan"), 1e6])
def test_nan_guard_restores_the_last_good_parameters(poison):
    """The first outer step reaches the minimum x = 1; the refresh before the second makes the
    energy NaN (or 1e6 higher: past the divergence factor) everywhere: the parameters of the
    first step are kept."""
    x = torch.tensor([3.0])
    offset = [0.0]
    refreshes = [0]

    def refresh():
        refreshes[0] += 1
        if refreshes[0] > 1:
            offset[0] = poison

    def loss():
        return ((x - 1.0) ** 2).sum() + offset[0]

    rep = run_stage([x], loss, refresh=refresh, max_outer=3, max_iter=20)
    assert torch.isfinite(x).all()
    np.testing.assert_allclose(x.detach().numpy(), [1.0], atol=1e-4)
    assert rep.losses[0] == pytest.approx(4.0) and len(rep.losses) == 2
    if poison > 1.0:
        assert rep.stopped == "diverged"


def test_the_line_search_backs_off_from_nan():
    """Where the energy is NaN (x < 2) the line search steps back: the stage ends at the edge of
    the finite region, never inside it."""
    x = torch.tensor([3.0])

    def loss():
        val = ((x - 1.0) ** 2).sum()
        return val * (float("nan") if float(x.detach()) < 2.0 else 1.0)

    run_stage([x], loss, max_outer=3, max_iter=5)
    assert float(x.detach()) >= 2.0 and torch.isfinite(loss())


def test_init_root_does_not_depend_on_the_first_orientation_asked(anny_model):
    """The init caches the body's root per shape; its float rounding once depended on the
    orientation of the first start a process tried, so a fit depended on what was fitted before."""
    from core.fit import init as fit_init
    from core.fit.init import _init_params

    base = anny_model.zero_params(1)
    target = np.array([0.3, -1.2, 0.9])
    R1 = Rotation.from_rotvec([0.3, 2.0, -0.4]).as_matrix()
    R2 = Rotation.from_rotvec([-1.1, 0.2, 2.7]).as_matrix()
    fit_init._ROOT_CACHE.clear()
    first = _init_params(anny_model, R1, target, base)["transl"]
    fit_init._ROOT_CACHE.clear()
    _init_params(anny_model, R2, target, base)
    after_another = _init_params(anny_model, R1, target, base)["transl"]
    assert torch.equal(first, after_another)


class _CountingProvider:
    """A free-zone provider that records what it was asked (thread-safe enough for one worker)."""

    def __init__(self, fail=False):
        self.calls, self.fail = [], fail

    def compute(self, centre, frame, prep, vertices):
        import threading

        self.calls.append((np.asarray(centre).copy(), frame, threading.current_thread().name))
        if self.fail:
            raise RuntimeError("provider failed")
        return FreeZone(points=np.zeros((1, 3), np.float32), field=None, info={"seconds": 0.01})


def test_zone_schedule_reuses_builds_ahead_and_hands_on_to_the_next_frame():
    from core.fit.zone_schedule import ZoneSchedule

    frame, nxt = object(), object()
    verts = torch.zeros(10, 3)
    prov, timings = _CountingProvider(), {"stages": {}}
    zs = ZoneSchedule(prov, FreeZoneConfig(reuse_within=0.03, prefetch=True), frame, None, timings)
    # the stage before an FZ stage: built ahead at its first outer step, not again while near
    zs.look_ahead(np.zeros(3), verts, None)
    zs.look_ahead(np.array([0.02, 0, 0]), verts, None)
    z1 = zs.zone_for("scene", np.array([0.01, 0, 0]), verts, None)
    assert len(prov.calls) == 1 and prov.calls[0][2].startswith("fz-freezone")
    assert "scene_freezone" in timings["background"] and "scene_freezone" not in timings["stages"]
    assert np.allclose(z1.info["centre"], 0.0)
    # a carried zone within reuse_within is kept; beyond it a new one is built in the foreground
    assert zs.zone_for("contact", np.array([0.0, 0.02, 0]), verts, z1) is z1
    z2 = zs.zone_for("contact", np.array([0.0, 0.1, 0]), verts, z1)
    assert z2 is not z1 and len(prov.calls) == 2 and "contact_freezone" in timings["stages"]
    # a zone built ahead around a root the body then left is not used
    zs.look_ahead(np.array([1.0, 0, 0]), verts, None)
    zs.zone_for("other", np.array([2.0, 0, 0]), verts, None)
    assert np.allclose(prov.calls[-1][0], [2.0, 0, 0]) and "other_freezone" in timings["stages"]
    # after the fit, the next frame's first zone is built from the final body; only a fit of THAT
    # frame starting from exactly that body takes it, any other builds its own
    zs.close()
    handed = zs.build_next(nxt, np.array([0.5, 0, 0]), verts)
    assert handed is not None and handed.frame is nxt
    t2 = {"stages": {}}
    zs2 = ZoneSchedule(prov, FreeZoneConfig(reuse_within=0.03, prefetch=True), nxt, None, t2, handed=handed)
    handed.wait()  # its build runs in the worker thread: count the calls once it has run
    n_calls = len(prov.calls)
    zs2.start_first(np.array([0.5, 0, 0]), verts.clone())
    assert zs2.pending is handed and len(prov.calls) == n_calls
    z3 = zs2.zone_for("scene", np.array([0.5, 0.01, 0]), verts, None)
    assert prov.calls[-1][1] is nxt and np.allclose(z3.info["centre"], [0.5, 0, 0]) and "scene_freezone" in t2["background"]
    zs3 = ZoneSchedule(prov, FreeZoneConfig(reuse_within=0.03, prefetch=True), nxt, None, {"stages": {}}, handed=handed)
    zs3.start_first(np.array([0.5, 0, 0]), verts + 0.001)   # another start: its own zone, from its own body
    assert zs3.pending is not handed
    zs3.pending.wait()
    other = ZoneSchedule(prov, FreeZoneConfig(reuse_within=0.03, prefetch=True), frame, None, {"stages": {}}, handed=handed)
    assert other.pending is None


def test_zone_schedule_without_prefetch_builds_nothing_ahead_and_errors_surface_in_the_foreground():
    from core.fit.zone_schedule import ZoneSchedule

    verts = torch.zeros(10, 3)
    prov = _CountingProvider()
    zs = ZoneSchedule(prov, FreeZoneConfig(reuse_within=0.03, prefetch=False), object(), None, {"stages": {}})
    zs.start_first(np.zeros(3), verts)
    assert zs.build_next(object(), np.zeros(3), verts) is None and prov.calls == []
    bad = _CountingProvider(fail=True)
    zs = ZoneSchedule(bad, FreeZoneConfig(reuse_within=0.03, prefetch=True), object(), None, {"stages": {}})
    zs.look_ahead(np.zeros(3), verts, None)
    with pytest.raises(RuntimeError, match="provider failed"):  # the worker failed: built again here, and raised
        zs.zone_for("scene", np.zeros(3), verts, None)
    assert len(bad.calls) == 2 and not bad.calls[1][2].startswith("fz-freezone")
