"""Known-answer tests of the truncated shadow volume (docs/method.md, section B)."""
import numpy as np
import pytest
import trimesh

from core.errors import FitError
from core.fit.shadow_volume import sample_rays, truncated_shadow_volume, tsv_raycaster
from core.geometry.raycast import RayCaster

CAM = np.zeros(3)


def patch(z=2.0, half=0.2, n=9):
    """Scan points on a square patch of the plane z = const, facing the camera at the origin."""
    u = np.linspace(-half, half, n)
    x, y = np.meshgrid(u, u, indexing="ij")
    return np.c_[x.ravel(), y.ravel(), np.full(x.size, z)]


def plane_mesh(z, lo=(-3.0, -3.0), hi=(3.0, 3.0)):
    v = np.array([[lo[0], lo[1], z], [hi[0], lo[1], z], [hi[0], hi[1], z], [lo[0], hi[1], z]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def expected_count(length, step=0.01):
    """Samples d = k * step with d < length, for lengths not within 1e-9 of a multiple."""
    q = length / step
    return int(np.floor(q)) + 1 if q % 1 > 1e-9 else int(round(q))


def test_sample_rays_counting_rule_is_robust():
    o = np.zeros((6, 3))
    d = np.tile([0.0, 0.0, 1.0], (6, 1))
    L = np.array([0.05, 0.03, 0.1, 0.055, 0.0, np.inf])
    L[0] = 0.1 - 0.05 + 1e-17            # 0.05 exactly, as computed
    L[1] = 0.1 * 3 / 10                  # 0.030000000000000002
    pts, counts = sample_rays(o, d, L, step=0.01, max_len=0.1)
    np.testing.assert_array_equal(counts, [5, 3, 10, 6, 0, 0])
    assert len(pts) == counts.sum()
    np.testing.assert_allclose(pts[:5, 2], [0, 0.01, 0.02, 0.03, 0.04])


def test_plane_5cm_behind_stops_at_5_samples():
    # scan points on a sphere of radius 2 round the camera, the scene 5 cm further: every ray is
    # normal to the scene sphere, so L = 5 cm up to the faceting (which only shortens it)
    scene = trimesh.creation.icosphere(subdivisions=5, radius=2.05)
    dirs = np.random.default_rng(0).standard_normal((200, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    scan = 2.0 * dirs
    tsv, rays = truncated_shadow_volume(scan, CAM, scene.vertices, scene.faces, return_rays=True)
    assert np.all(rays["lengths"] <= 0.05 + 1e-9) and np.all(rays["lengths"] > 0.045)
    np.testing.assert_array_equal(rays["counts"], 5)
    assert tsv.shape == (200 * 5, 3) and tsv.dtype == np.float32
    r = np.linalg.norm(tsv, axis=1).reshape(200, 5)
    np.testing.assert_allclose(r, np.tile(2.0 + np.arange(5) * 0.01, (200, 1)), atol=1e-6)


def test_plane_behind_patch_counts_follow_the_d_lt_L_rule():
    scan = patch(z=2.0)
    sv, sf = plane_mesh(2.05)
    tsv, rays = truncated_shadow_volume(scan, CAM, sv, sf, return_rays=True)
    cos = scan[:, 2] / np.linalg.norm(scan, axis=1)
    L_true = 0.05 / cos
    np.testing.assert_allclose(rays["lengths"], L_true, atol=1e-7)
    expect = [expected_count(x) for x in L_true]
    np.testing.assert_array_equal(rays["counts"], expect)
    centre = np.flatnonzero(np.all(np.isclose(scan[:, :2], 0), axis=1))[0]
    assert rays["counts"][centre] == 5                     # on-axis ray: d = 0 .. 0.04
    assert np.all(tsv[:, 2] <= 2.05 + 1e-6)


def test_far_plane_gives_all_ten_samples():
    scan = patch(z=2.0)
    sv, sf = plane_mesh(3.0)
    tsv, rays = truncated_shadow_volume(scan, CAM, sv, sf, return_rays=True)
    np.testing.assert_array_equal(rays["counts"], 10)
    dirs = scan / np.linalg.norm(scan, axis=1, keepdims=True)
    expect = scan[:, None, :] + dirs[:, None, :] * (np.arange(10) * 0.01)[None, :, None]
    np.testing.assert_allclose(tsv, expect.reshape(-1, 3), atol=1e-6)


def test_box_behind_part_of_the_scan():
    scan = patch(z=2.0, half=0.2, n=9)
    box = trimesh.creation.box(extents=(0.5, 1.0, 0.2))
    box.apply_translation([0.325, 0.0, 2.025 + 0.1])   # front face z = 2.025, x in [.075, .575]
    tsv, rays = truncated_shadow_volume(scan, CAM, box.vertices, box.faces, return_rays=True)
    behind = scan[:, 0] > 0.06
    assert behind.sum() == 27
    np.testing.assert_array_equal(rays["counts"][behind], 3)     # L = 2.5 cm / cos
    np.testing.assert_array_equal(rays["counts"][~behind], 10)
    assert len(tsv) == 27 * 3 + 54 * 10


def test_no_scene_room_box_alone():
    scan = patch(z=2.0)
    tsv, rays = truncated_shadow_volume(scan, CAM, None, None, return_rays=True)
    assert np.all(np.isfinite(rays["lengths"]))
    np.testing.assert_allclose(rays["lengths"], 0.5 / (scan[:, 2] / np.linalg.norm(scan, axis=1)),
                               atol=1e-6)       # the wall 0.5 m (margin) behind the scan
    assert len(tsv) == len(scan) * 10
    # empty arrays behave like None
    tsv2 = truncated_shadow_volume(scan, CAM, np.zeros((0, 3)), np.zeros((0, 3), int))
    np.testing.assert_array_equal(tsv, tsv2)


def test_tsv_mean_sits_behind_scan_centroid():
    rng = np.random.default_rng(1)
    scan = patch(z=2.5, half=0.3, n=30) + rng.normal(0, 0.01, (900, 3))
    cam = np.array([0.2, -0.1, 0.0])
    sv, sf = plane_mesh(2.6)
    tsv = truncated_shadow_volume(scan, cam, sv, sf, n_points=1024, rng=rng)
    view = scan.mean(0) - cam
    view /= np.linalg.norm(view)
    offset = (tsv.mean(0) - scan.mean(0)) @ view
    assert 0.02 < offset < 0.05                   # about half the ~10 cm truncation length


def test_subsampling_is_deterministic_and_uses_n_points():
    rng = np.random.default_rng(2)
    scan = patch(z=2.0, half=0.3, n=50) + rng.normal(0, 0.005, (2500, 3))
    sv, sf = plane_mesh(2.5)
    a, ra = truncated_shadow_volume(scan, CAM, sv, sf, n_points=300, rng=7, return_rays=True)
    b = truncated_shadow_volume(scan, CAM, sv, sf, n_points=300, rng=np.random.default_rng(7))
    c, rc = truncated_shadow_volume(scan, CAM, sv, sf, n_points=300, rng=8, return_rays=True)
    np.testing.assert_array_equal(a, b)
    assert len(ra["scan_index"]) == 300 and len(np.unique(ra["scan_index"])) == 300
    assert not np.array_equal(ra["scan_index"], rc["scan_index"])
    np.testing.assert_array_equal(truncated_shadow_volume(scan, CAM, sv, sf, n_points=300),
                                  truncated_shadow_volume(scan, CAM, sv, sf, n_points=300))


def test_missed_rays_are_dropped_and_raycaster_reused():
    scan = patch(z=2.0, half=0.2, n=4)                             # no point at x = 0
    sv, sf = plane_mesh(2.5, lo=(-3.0, -3.0), hi=(0.0, 3.0))      # covers only x < 0
    rc = RayCaster(sv, sf)                                         # no room box: rays can miss
    tsv, rays = truncated_shadow_volume(scan, CAM, None, None, raycaster=rc, return_rays=True)
    missed = scan[:, 0] > 0
    assert np.all(np.isinf(rays["lengths"][missed])) and np.all(rays["counts"][missed] == 0)
    assert len(tsv) == (~missed).sum() * 10
    assert np.all(tsv[:, 0] <= 1e-9)
    # a prebuilt tsv_raycaster gives the same answer as building one inside
    rc2 = tsv_raycaster(sv, sf, extra_points=np.r_[scan, CAM[None]])
    np.testing.assert_array_equal(truncated_shadow_volume(scan, CAM, sv, sf),
                                  truncated_shadow_volume(scan, CAM, None, None, raycaster=rc2))


def test_errors():
    sv, sf = plane_mesh(2.5, lo=(5.0, 5.0), hi=(6.0, 6.0))
    with pytest.raises(FitError):
        truncated_shadow_volume(np.zeros((0, 3)), CAM, sv, sf)
    with pytest.raises(FitError):
        truncated_shadow_volume(patch(), CAM, None, None, raycaster=RayCaster(sv, sf))
