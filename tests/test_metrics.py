"""Known-answer tests of core.metrics (docs/method.md, section E)."""
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from core import metrics
from core.errors import ParameterError
from core.geometry.grid import DenseGrid, grid_points

BOX_LO = np.array([0.0, 0.0, 0.0])
BOX_HI = np.array([1.0, 1.0, 0.5])


def box_sdf(p):
    """Scene SDF of a solid box [BOX_LO, BOX_HI]: negative inside (exact)."""
    p = np.asarray(p, dtype=np.float64)
    c, h = (BOX_LO + BOX_HI) / 2, (BOX_HI - BOX_LO) / 2
    q = np.abs(p - c) - h
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)


def body_like_points(n=4000, seed=0):
    """A 'body': points in a vertical ellipsoid centred on the box's top face (z = 0.5), so half
    of them (those below z = 0.5) lie inside the box."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r = rng.random(n) ** (1 / 3)
    pts = u * r[:, None] * [0.15, 0.1, 0.4] + [0.5, 0.5, 0.5]
    return pts


def test_nc_vnc_half_inside_box_analytic_and_grid():
    verts = body_like_points(4000, seed=1)
    # surface-ish "vertices": push the points to the ellipsoid surface
    c = np.array([0.5, 0.5, 0.5])
    axes = np.array([0.15, 0.1, 0.4])
    e = (verts - c) / axes
    surf = c + e / np.linalg.norm(e, axis=1, keepdims=True) * axes
    inside_frac = float((surf[:, 2] < 0.5).mean())
    assert metrics.nc(surf, box_sdf) == pytest.approx(1 - inside_frac, abs=1e-12)
    assert metrics.nc(surf, box_sdf) == pytest.approx(0.5, abs=0.03)
    internal = body_like_points(4000, seed=2)
    assert metrics.vnc(internal, box_sdf) == pytest.approx(float((internal[:, 2] >= 0.5).mean()))
    assert metrics.vnc(internal, box_sdf) == pytest.approx(0.5, abs=0.03)

    lo, hi, dim = np.array([-0.5, -0.5, -0.5]), np.array([1.5, 1.5, 1.5]), 41
    grid = DenseGrid(box_sdf(grid_points(lo, hi, dim)).reshape(dim, dim, dim), lo, hi)
    # the trilinear SDF differs from the exact one only within a cell of the box surface
    assert abs(metrics.nc(surf, grid) - metrics.nc(surf, box_sdf)) < 0.02
    assert abs(metrics.vnc(internal, grid) - metrics.vnc(internal, box_sdf)) < 0.02
    assert metrics.vnc(internal, grid) == pytest.approx(0.5, abs=0.04)
    # all free / all colliding
    assert metrics.nc(surf + [0, 0, 2.0], box_sdf) == 1.0
    assert metrics.nc(np.full((5, 3), 0.25), grid) == 0.0


def test_jpe_v2v_known_offsets():
    rng = np.random.default_rng(3)
    gt = rng.standard_normal((24, 3))
    pred = gt + [0.03, 0.04, 0.0]                         # 5 cm everywhere
    assert metrics.jpe(pred, gt) == pytest.approx(50.0)
    assert metrics.v2v(pred, gt) == pytest.approx(50.0)
    batch_gt = np.stack([gt, gt])
    batch_pred = np.stack([gt + [0.01, 0, 0], gt + [0, 0.03, 0]])
    assert metrics.jpe(batch_pred, batch_gt) == pytest.approx(20.0)
    with pytest.raises(ParameterError):
        metrics.jpe(gt, gt[:10])


def test_procrustes_metrics_zero_for_similarity_copy():
    rng = np.random.default_rng(4)
    gt = rng.standard_normal((500, 3)) * [0.2, 0.8, 0.1]
    R = Rotation.from_euler("xyz", [10, -30, 75], degrees=True).as_matrix()
    pred = 1.3 * gt @ R.T + [0.5, -1.0, 2.0]
    assert metrics.v2v(pred, gt) > 100
    assert metrics.pa_v2v(pred, gt) == pytest.approx(0.0, abs=1e-9)
    assert metrics.pa_jpe(pred[:24], gt[:24]) == pytest.approx(0.0, abs=1e-9)
    # per frame in a batch
    batch = np.stack([pred, gt + 1.0])
    assert metrics.pa_v2v(batch, np.stack([gt, gt])) == pytest.approx(0.0, abs=1e-9)
    # non-rigid noise is not removed
    noisy = gt + rng.normal(0, 0.01, gt.shape)
    assert 0 < metrics.pa_v2v(noisy, gt) <= metrics.v2v(noisy, gt)


def test_pm_zero_on_vertices_and_known_offsets():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    v = np.asarray(mesh.vertices)
    assert metrics.pm(v[::3], v) == pytest.approx(0.0, abs=1e-12)
    # scan points 2 cm out along the normal of each vertex (nearest vertex stays the same)
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    scan = v + 0.02 * n
    assert metrics.pm(scan, v) == pytest.approx(20.0, abs=1e-9)
    assert metrics.pm_sq(scan, v) == pytest.approx(0.02 ** 2 * 1000, rel=1e-9)   # 0.4 x 1e-3 m^2
    # to the surface: a face centre is at distance 0 from the triangles, not from the vertices
    centres = np.asarray(mesh.triangles_center)
    assert metrics.pm(centres, v, mesh.faces) == pytest.approx(0.0, abs=1e-9)
    assert metrics.pm(centres, v) > 10


def test_visible_ratio_and_frame_metrics():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    v = np.asarray(mesh.vertices)
    front = v[v[:, 2] > 0]
    assert metrics.visible_ratio(v, front) == pytest.approx(len(front) / len(v))
    assert metrics.visible_ratio(v, np.zeros((0, 3))) == 0.0

    joints = v[:10]
    out = metrics.frame_metrics(pred_vertices=v + [0, 0, 0.01], pred_joints=joints,
                                gt_vertices=v, gt_joints=joints, scan_points=v + [0, 0, 0.01],
                                faces=mesh.faces, sdf=lambda p: p[:, 2] + 10.0,
                                internal_points=v * 0.5)
    assert set(out) == {"jpe", "pa_jpe", "v2v", "pa_v2v", "pm", "pm_sq", "pm_surface", "nc",
                        "vnc", "visible_ratio"}
    assert out["v2v"] == pytest.approx(10.0) and out["pa_v2v"] == pytest.approx(0.0, abs=1e-9)
    assert out["jpe"] == 0.0 and out["pm"] == pytest.approx(0.0, abs=1e-12)
    assert out["nc"] == 1.0 and out["vnc"] == 1.0
    assert metrics.frame_metrics(gt_joints=joints) == {}
    with pytest.raises(ParameterError):
        metrics.nc(v, "not an sdf")
