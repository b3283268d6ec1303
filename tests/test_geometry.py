"""Known-answer tests of core.geometry: grids, trilinear lookup, SDF, ray casting, nearest
neighbours, Procrustes."""
import json
import warnings

import numpy as np
import pytest
import torch
import trimesh
from scipy.interpolate import RegularGridInterpolator
from scipy.spatial.transform import Rotation

from core.errors import InputFileError, ParameterError
from core.geometry.grid import DenseGrid, grid_points, trilinear
from core.geometry.nearest import NearestIndex, distance_field, nearest_distance, nodes_within
from core.geometry.procrustes import similarity_procrustes, similarity_procrustes_torch
from core.geometry.raycast import RayCaster, room_box
from core.geometry.sdf import (
    cached_scene_sdf,
    check_mesh,
    compute_scene_sdf,
    load_prox_sdf,
    save_prox_sdf,
    sdf_cache_path,
    signed_distance,
)

LO = np.array([-1.0, 0.5, 2.0])
HI = np.array([1.0, 2.0, 3.5])


def linear_grid(dim=9, coef=(0.3, -1.2, 2.5), c0=0.7):
    pts = grid_points(LO, HI, dim)
    vals = pts @ np.array(coef) + c0
    return DenseGrid(vals.reshape(dim, dim, dim), LO, HI), np.array(coef), c0


# --------------------------------------------------------------------------- grid / trilinear

def test_grid_node_convention():
    g, _, _ = linear_grid(dim=5)
    pts = g.points()
    assert pts.shape == (125, 3)
    np.testing.assert_allclose(pts[0], LO)
    np.testing.assert_allclose(pts[-1], HI)
    # node (i, j, k) = min + (max - min) * (i, j, k) / (D - 1), C order of [x, y, z]
    i, j, k = 1, 3, 2
    np.testing.assert_allclose(pts[i * 25 + j * 5 + k], LO + (HI - LO) * np.array([i, j, k]) / 4)
    np.testing.assert_allclose(g.spacing, (HI - LO) / 4)


def test_trilinear_exact_for_linear_field():
    g, coef, c0 = linear_grid()
    rng = np.random.default_rng(0)
    p = LO + (HI - LO) * rng.random((500, 3))
    pt = torch.tensor(p, requires_grad=True)
    out = g.lookup(pt)
    np.testing.assert_allclose(out.detach().numpy(), p @ coef + c0, atol=1e-5)  # grid is float32
    out.sum().backward()
    np.testing.assert_allclose(pt.grad.numpy(), np.broadcast_to(coef, p.shape), atol=1e-4)
    # nodes are reproduced
    np.testing.assert_allclose(g(g.points()), g.values.reshape(-1), atol=1e-6)


def test_trilinear_matches_scipy_and_batches():
    rng = np.random.default_rng(1)
    dim = 12
    vals = rng.standard_normal((dim, dim, dim))
    axes = [np.linspace(LO[a], HI[a], dim) for a in range(3)]
    ref = RegularGridInterpolator(axes, vals)
    p = LO + (HI - LO) * rng.random((2, 300, 3))
    out = trilinear(torch.tensor(vals), LO, HI, torch.tensor(p))
    assert out.shape == (2, 300)
    np.testing.assert_allclose(out.numpy(), ref(p.reshape(-1, 3)).reshape(2, 300), atol=1e-10)


def test_trilinear_border_padding_and_gradcheck():
    g, coef, c0 = linear_grid()
    outside = np.array([[-5.0, 1.0, 2.5], [0.0, 10.0, 3.0], [3.0, -4.0, 9.0]])
    clamped = np.clip(outside, LO, HI)
    pt = torch.tensor(outside, requires_grad=True)
    out = g.lookup(pt)
    np.testing.assert_allclose(out.detach().numpy(), clamped @ coef + c0, atol=1e-5)
    out.sum().backward()
    inside_axis = (outside > LO) & (outside < HI)
    np.testing.assert_allclose(pt.grad.numpy(), np.where(inside_axis, coef, 0.0), atol=1e-4)

    vals = torch.tensor(np.random.default_rng(2).standard_normal((6, 6, 6)))
    p = torch.tensor(LO + (HI - LO) * np.random.default_rng(3).random((20, 3)), requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: trilinear(vals, LO, HI, x), (p,))


def test_dense_grid_validation():
    with pytest.raises(ParameterError):
        DenseGrid(np.zeros((4, 4, 3)), LO, HI)
    with pytest.raises(ParameterError):
        DenseGrid(np.zeros((4, 4, 4)), HI, LO)


# --------------------------------------------------------------------------- SDF

def test_sphere_sdf_sign_and_magnitude():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    grid = compute_scene_sdf(sphere.vertices, sphere.faces, dim=24, padding=0.2)
    np.testing.assert_allclose(grid.grid_min, -0.7, atol=1e-3)
    np.testing.assert_allclose(grid.grid_max, 0.7, atol=1e-3)
    assert grid.values.dtype == np.float32
    r = np.linalg.norm(grid.points(), axis=1)
    exact = (r - 0.5).reshape(grid.values.shape)
    assert np.abs(grid.values - exact).max() < 0.005           # faceting error of the icosphere
    assert grid.values[12, 12, 12] < 0 and grid.values[0, 0, 0] > 0
    # the pseudo-normal sign agrees on a watertight mesh
    q = np.array([[0.0, 0.0, 0.0], [0.6, 0.0, 0.0], [0.0, 0.3, 0.1]])
    d_wn = signed_distance(q, sphere.vertices, sphere.faces)
    d_pn = signed_distance(q, sphere.vertices, sphere.faces, sign="pseudonormal")
    np.testing.assert_allclose(d_wn, d_pn, atol=1e-9)
    np.testing.assert_allclose(d_wn, np.linalg.norm(q, axis=1) - 0.5, atol=0.005)
    with pytest.raises(ParameterError):
        signed_distance(q, sphere.vertices, sphere.faces, sign="bogus")


def test_winding_number_sign_survives_a_hole():
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    holed_faces = box.faces[2:]                                  # drop one side's two triangles
    q = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.2], [2.0, 0.0, 0.0]])
    d = signed_distance(q, box.vertices, holed_faces)
    assert d[0] < 0 and d[1] < 0 and d[2] > 0


def test_prox_sdf_roundtrip_and_errors(tmp_path):
    g, _, _ = linear_grid(dim=7)
    npy, js = tmp_path / "room_sdf.npy", tmp_path / "room.json"
    save_prox_sdf(g, npy, js)
    raw = np.load(npy)
    assert raw.shape == (7 ** 3,) and raw.dtype == np.float32
    meta = json.loads(js.read_text())
    assert meta["dim"] == 7 and np.allclose(meta["min"], LO) and np.allclose(meta["max"], HI)
    back = load_prox_sdf(npy, js)
    np.testing.assert_array_equal(back.values, g.values)
    np.testing.assert_allclose(back.grid_min, LO)
    # flat C order of [x, y, z]
    assert raw[1 * 49 + 2 * 7 + 3] == g.values[1, 2, 3]

    with pytest.raises(InputFileError, match="missing_sdf.npy"):
        load_prox_sdf(tmp_path / "missing_sdf.npy", js)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"min": [0, 0, 0], "max": [1, 1, 1], "dim": 8}))
    with pytest.raises(InputFileError, match="dim 8"):
        load_prox_sdf(npy, bad)
    bad.write_text("{not json")
    with pytest.raises(InputFileError, match="bad.json"):
        load_prox_sdf(npy, bad)


def test_cached_scene_sdf(tmp_path):
    box = trimesh.creation.box(extents=(1.0, 0.5, 0.8))
    g1 = cached_scene_sdf(box.vertices, box.faces, tmp_path, dim=10)
    npy, js = sdf_cache_path(box.vertices, box.faces, tmp_path, dim=10)
    assert npy.exists() and js.exists()
    np.save(npy, np.full(1000, 7.0, np.float32))                # a cache hit reads the file
    assert np.all(cached_scene_sdf(box.vertices, box.faces, tmp_path, dim=10).values == 7.0)
    moved = box.vertices + 0.01
    assert sdf_cache_path(moved, box.faces, tmp_path, dim=10)[0] != npy
    assert sdf_cache_path(box.vertices, box.faces, tmp_path, dim=12)[0] != npy
    assert g1.values.min() < 0 < g1.values.max()


def test_check_mesh():
    box = trimesh.creation.box()
    assert check_mesh(box.vertices, box.faces) == []
    w = check_mesh(box.vertices, box.faces[1:])
    assert any("holes" in s for s in w)
    faces = np.concatenate([box.faces, [[0, 0, 1]]])
    assert any("degenerate" in s for s in check_mesh(box.vertices, faces))
    flipped = box.faces.copy()
    flipped[0] = flipped[0, ::-1]
    assert any("winding" in s for s in check_mesh(box.vertices, flipped))
    with pytest.raises(ParameterError):
        check_mesh(box.vertices, box.faces + 100)


# --------------------------------------------------------------------------- ray casting

def plane(z, half=1.0):
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


@pytest.mark.parametrize("backend", ["embree", "numpy"])
def test_first_hit_distance_plane(backend):
    rc = RayCaster(*plane(2.0, half=2.0), backend=backend)
    o = np.array([[0.0, 0.0, 0.0], [0.3, -0.2, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 3.0],
                  [5.0, 5.0, 0.0]])
    d = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0], [0.6, 0.0, 0.8], [0.0, 0.0, 1.0],
                  [0.0, 0.0, 1.0]])
    dist = rc.first_hit_distance(o, d)
    np.testing.assert_allclose(dist[:3], [2.0, 1.0, 2.5], atol=1e-6)
    assert np.isinf(dist[3]) and np.isinf(dist[4])


def test_embree_matches_numpy_on_random_rays():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.7)
    rng = np.random.default_rng(4)
    o = rng.uniform(-0.3, 0.3, (200, 3))
    d = rng.standard_normal((200, 3))
    de = RayCaster(mesh.vertices, mesh.faces, backend="embree").first_hit_distance(o, d)
    dn = RayCaster(mesh.vertices, mesh.faces, backend="numpy").first_hit_distance(o, d)
    np.testing.assert_allclose(de, dn, atol=1e-5)
    assert np.all(np.isfinite(de))


def test_visible():
    occluder_v, occluder_f = plane(1.0, half=0.2)
    rc = RayCaster(occluder_v, occluder_f)
    cam = np.zeros(3)
    pts = np.array([[0.0, 0.0, 2.0],      # behind the occluder
                    [0.5, 0.0, 2.0],      # beside it (ray passes at x = 0.25)
                    [0.0, 0.0, 0.5],      # in front of it
                    [0.1, 0.1, 1.0]])     # on it: visible (eps)
    np.testing.assert_array_equal(rc.visible(pts, cam), [False, True, True, True])


def test_the_scene_hides_body_vertices_behind_it_but_not_those_sunk_into_it():
    """A sphere 2 m in front of the camera behind a small plate: the plate hides the sphere's
    middle; vertices marked as sunk into the scene stay visible, the others it hid do not."""
    from core.fit.terms import visible_vertices

    body = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    v = np.asarray(body.vertices) + [0.0, 0.0, 2.0]
    normals = np.asarray(body.vertex_normals)
    cam = np.zeros(3)
    plate = RayCaster(*plane(1.0, half=0.05))
    alone = visible_vertices(v, body.faces, normals, cam)
    hidden = visible_vertices(v, body.faces, normals, cam, scene_raycaster=plate)
    behind = alone & ~hidden
    assert behind.sum() > 10 and not (hidden & ~alone).any()
    assert np.all(np.abs(v[behind, :2]).max(1) < 0.05 * v[behind, 2] + 0.01)   # inside the plate's shadow
    sunk = v[:, 0] < 0.0
    kept = visible_vertices(v, body.faces, normals, cam, scene_raycaster=plate, sunk=sunk)
    np.testing.assert_array_equal(kept, hidden | (behind & sunk))
    assert (behind & sunk).any() and (behind & ~sunk).any()


def test_room_box_faces_inward_no_floor():
    rng = np.random.default_rng(5)
    scene = rng.uniform([0, 0, 0], [4, 3, 2.5], (100, 3))
    v, f = room_box(scene, margin=0.5)
    assert v.shape == (8, 3) and f.shape == (10, 3)
    np.testing.assert_allclose(v.min(0), scene.min(0) - 0.5)
    np.testing.assert_allclose(v.max(0), scene.max(0) + 0.5)
    tri = v[f]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    to_centre = v.mean(0) - tri.mean(1)
    assert np.all(np.einsum("ij,ij->i", normals, to_centre) > 0)
    assert not np.any(np.all(np.isclose(tri[:, :, 2], v[:, 2].min()), axis=1))  # no floor
    rc = RayCaster(v, f)
    o = np.tile(scene.mean(0), (6, 1))
    d = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]])
    dist = rc.first_hit_distance(o, d)
    assert np.all(np.isfinite(dist[:5])) and np.isinf(dist[5])


def test_numpy_fallback_warns(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def fake_import(name, *a, **k):
        if name.startswith("trimesh.ray.ray_pyembree") or name == "embreex":
            raise ImportError("no embree")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        rc = RayCaster(*plane(1.0))
    assert rc.backend == "numpy"
    assert any("Embree unavailable" in str(w.message) for w in rec)
    np.testing.assert_allclose(rc.first_hit_distance([[0, 0, 0.0]], [[0, 0, 1.0]]), [1.0])


# --------------------------------------------------------------------------- nearest

def test_nearest_index_query_matches_cdist_and_gradients():
    rng = np.random.default_rng(6)
    y = rng.standard_normal((300, 3))
    x = torch.tensor(rng.standard_normal((100, 3)), requires_grad=True)
    dist, idx = NearestIndex(y).query(x)
    brute = torch.cdist(x.detach(), torch.tensor(y))
    np.testing.assert_allclose(dist.detach().numpy(), brute.min(1).values.numpy(), atol=1e-12)
    np.testing.assert_array_equal(idx.numpy(), brute.argmin(1).numpy())
    dist.sum().backward()
    # d/dx |x - y*| = (x - y*) / |x - y*|
    g = (x.detach().numpy() - y[idx.numpy()]) / dist.detach().numpy()[:, None]
    np.testing.assert_allclose(x.grad.numpy(), g, atol=1e-12)
    sq, _ = NearestIndex(y).query(x, squared=True)
    np.testing.assert_allclose(sq.detach().numpy(), dist.detach().numpy() ** 2, atol=1e-12)


def test_nearest_distance_both_sides_finite_differences():
    rng = np.random.default_rng(7)
    x = torch.tensor(rng.standard_normal((40, 3)), requires_grad=True)
    y = torch.tensor(rng.standard_normal((60, 3)), requires_grad=True)
    d, idx = nearest_distance(x, y, return_index=True)
    brute = torch.cdist(x.detach(), y.detach())
    np.testing.assert_allclose(d.detach().numpy(), brute.min(1).values.numpy(), atol=1e-12)
    np.testing.assert_array_equal(idx.numpy(), brute.argmin(1).numpy())
    # gradients vs central finite differences of the brute-force loss, for x and y
    w = torch.tensor(rng.random(40))
    (d * w).sum().backward()

    def loss(xa, ya):
        return float((torch.cdist(xa, ya).min(1).values * w).sum())

    h = 1e-6
    for tensor, grad, which in ((x, x.grad, 0), (y, y.grad, 1)):
        base = tensor.detach().clone()
        for r, c in [(0, 0), (3, 2), (7, 1), (11, 0)]:
            plus, minus = base.clone(), base.clone()
            plus[r, c] += h
            minus[r, c] -= h
            args_p = (plus, y.detach()) if which == 0 else (x.detach(), plus)
            args_m = (minus, y.detach()) if which == 0 else (x.detach(), minus)
            fd = (loss(*args_p) - loss(*args_m)) / (2 * h)
            assert abs(fd - float(grad[r, c])) < 1e-6
    assert y.grad.abs().sum() > 0


def test_nearest_zero_distance_gradient_is_finite():
    y = torch.zeros(1, 3, requires_grad=True)
    x = torch.zeros(2, 3, requires_grad=True)
    nearest_distance(x, y).sum().backward()
    assert torch.isfinite(x.grad).all() and torch.isfinite(y.grad).all()


def test_distance_field_vs_brute_force():
    rng = np.random.default_rng(8)
    pts = rng.uniform(-0.5, 0.5, (400, 3))
    lo, hi, dim = np.full(3, -0.6), np.full(3, 0.6), 25
    field = distance_field(pts, lo, hi, dim)
    assert field.values.shape == (dim, dim, dim)
    q = rng.uniform(-0.6, 0.6, (2000, 3))
    brute = torch.cdist(torch.tensor(q), torch.tensor(pts)).min(1).values.numpy()
    err = np.abs(field(q) - brute)
    bound = field.spacing.max() * np.sqrt(3) / 2 + 1e-6
    assert err.max() < bound
    # exact at the nodes
    nodes = field.points()[::97]
    brute_n = torch.cdist(torch.tensor(nodes), torch.tensor(pts)).min(1).values.numpy()
    np.testing.assert_allclose(field(nodes), brute_n, atol=1e-6)
    # truncation
    t = distance_field(pts, lo, hi, dim, truncate=0.05)
    np.testing.assert_allclose(t.values, np.minimum(field.values, 0.05), atol=1e-7)



@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nodes_within_matches_a_query_per_node(seed):
    """The distance-transform shortcut gives exactly the k-d answer, points outside the box too."""
    rng = np.random.default_rng(seed)
    lo = rng.uniform(-1, 0, 3)
    hi = lo + rng.uniform(1.0, 2.0, 3)      # an anisotropic box: spacing differs per axis
    dim = int(rng.integers(12, 40))
    pts = rng.normal(0, 0.3, (int(rng.integers(50, 3000)), 3)) + (lo + hi) / 2
    pts = np.concatenate([pts, hi + rng.uniform(0.05, 0.3, (20, 3))])   # beyond the box
    nodes = grid_points(lo, hi, dim)
    idx = np.flatnonzero(rng.random(len(nodes)) < 0.6)
    for radius in (0.05, 0.25, 0.4):
        brute = torch.cdist(torch.tensor(nodes[idx]), torch.tensor(pts)).min(1).values.numpy() <= radius
        got = nodes_within(pts, lo, hi, dim, idx, radius)
        assert 0 < brute.sum() < len(idx)
        np.testing.assert_array_equal(got, brute)
    assert not nodes_within(np.zeros((0, 3)), lo, hi, dim, idx, 0.4).any()


# --------------------------------------------------------------------------- procrustes

def random_similarity(seed):
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    return rng.uniform(0.5, 2.0), R, rng.standard_normal(3)


def test_procrustes_recovers_known_similarity():
    X = np.random.default_rng(9).standard_normal((50, 3))
    s, R, t = random_similarity(10)
    Y = s * X @ R.T + t
    s2, R2, t2, Xa = similarity_procrustes(X, Y)
    assert abs(s2 - s) < 1e-10
    np.testing.assert_allclose(R2, R, atol=1e-10)
    np.testing.assert_allclose(t2, t, atol=1e-10)
    np.testing.assert_allclose(Xa, Y, atol=1e-10)


def test_procrustes_reflection_gives_proper_rotation():
    rng = np.random.default_rng(11)
    # planar points: a mirror image is reachable by a proper rotation (exact fit)
    P = np.c_[rng.standard_normal((30, 2)), np.zeros(30)]
    Y = P * [-1.0, 1.0, 1.0]
    s, R, t, Xa = similarity_procrustes(P, Y)
    assert abs(np.linalg.det(R) - 1) < 1e-10
    np.testing.assert_allclose(Xa, Y, atol=1e-10)
    # generic 3D points mirrored: det +1 and the rotation is the best proper one (Kabsch)
    X = rng.standard_normal((40, 3))
    Y = X * [1.0, 1.0, -1.0]
    s, R, t, Xa = similarity_procrustes(X, Y)
    assert abs(np.linalg.det(R) - 1) < 1e-10
    Xc, Yc = X - X.mean(0), Y - Y.mean(0)
    best, _ = Rotation.align_vectors(Yc, Xc)
    np.testing.assert_allclose(R, best.as_matrix(), atol=1e-8)
    assert s < 1.0   # shrinking is optimal when the rotation cannot match


def test_procrustes_torch_batched_matches_numpy():
    rng = np.random.default_rng(12)
    X = rng.standard_normal((3, 20, 3))
    Y = rng.standard_normal((3, 20, 3))
    s, R, t, Xa = similarity_procrustes_torch(torch.tensor(X), torch.tensor(Y))
    assert s.shape == (3,) and R.shape == (3, 3, 3) and Xa.shape == (3, 20, 3)
    for b in range(3):
        sn, Rn, tn, Xn = similarity_procrustes(X[b], Y[b])
        assert abs(float(s[b]) - sn) < 1e-9
        np.testing.assert_allclose(R[b].numpy(), Rn, atol=1e-9)
        np.testing.assert_allclose(t[b].numpy(), tn, atol=1e-9)
        np.testing.assert_allclose(Xa[b].numpy(), Xn, atol=1e-9)
    s1, R1, t1, X1 = similarity_procrustes_torch(torch.tensor(X[0]), torch.tensor(Y[0]))
    assert s1.dim() == 0 and R1.shape == (3, 3)
