"""SMPL-X end to end in the engine: ``fz fit`` with every method on the tiny PROX folder of
``prox_fixtures``, with the synthetic SMPL-X file of ``smplx_synthetic`` (the real vertex, face
and joint counts; the licensed file is never needed). The fits run a few iterations only: they
test that SMPL-X goes through every stage and term and comes out in PROX's layout, not accuracy.
"""
import json

import numpy as np
import pytest
from smplx_synthetic import synthetic_smplx_arrays, write_synthetic_smplx

from core.body.smplx_joints import NUM_VERTICES
from core.cli import main
from core.data import read_fit
from tests import prox_fixtures as F

FAST = ["--set", "optim.max_iter=2", "--set", "optim.max_outer=1", "--set", "init.max_iter=3",
        "--set", "init.yaw_sweep_deg=90.0", "--set", "init.always_flip=false", "--set", "scene.sdf_dim=16",
        "--no-progress"]
SMPLX_KEYS = ("betas", "body_pose", "global_orient", "transl", "left_hand_pose", "right_hand_pose", "jaw_pose",
              "expression")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return F.build_dataset(tmp_path_factory.mktemp("prox"))


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    return write_synthetic_smplx(tmp_path_factory.mktemp("smplx") / "SMPLX_NEUTRAL.npz")


def _fit(dataset, out, model_file, method, *extra):
    return main(["fit", "--data", str(dataset), "--recording", F.REC_GOOD, "--frames", "0", "--method", method,
                 "--out", str(out), "--body-model", "smplx", "--model-path", str(model_file), *FAST, *extra])


@pytest.mark.slow  # the synthetic file takes seconds to make; the fits below share it
def test_the_synthetic_file_leaves_vertices_unused(model_file):
    """The fits below run on a model whose faces leave vertices unused, at the end of the vertex
    list as well (a frame context once counted vertices as ``faces.max() + 1``)."""
    faces = np.load(model_file)["f"]
    assert faces.max() + 1 < NUM_VERTICES and len(np.unique(faces)) < NUM_VERTICES


@pytest.mark.slow
@pytest.mark.parametrize("method", ["smplify-d", "prox-d", "fz-tsv"])
def test_fz_fit_with_smplx(dataset, model_file, tmp_path, method):
    out = tmp_path / method
    assert _fit(dataset, out, model_file, method) == 0
    frame = F.GOOD_FRAMES[0]
    fit = read_fit(out / F.REC_GOOD / "results" / frame)
    assert fit["body_model"] == "smplx"
    for key in SMPLX_KEYS:
        assert np.isfinite(fit[key]).all(), key
        assert np.array_equal(fit[key], fit["model_params"][key]), key
    assert fit["body_pose"].shape == (1, 63) and fit["betas"].shape == (1, 10)
    assert fit["left_hand_pose"].shape == (1, 45) and fit["expression"].shape == (1, 10)
    # hands and face are held at rest unless a stage optimises them
    for key in ("left_hand_pose", "right_hand_pose", "jaw_pose", "expression"):
        assert not fit[key].any(), key
    assert np.abs(fit["body_pose"]).max() > 0  # the body did move
    mesh = (out / F.REC_GOOD / "meshes" / frame / "000.ply").read_bytes()
    assert f"element vertex {NUM_VERTICES}".encode() in mesh
    run = json.loads((out / "run.json").read_text())
    assert run["body_model"] == {"name": "smplx", "topology": None, "num_vertices": NUM_VERTICES}
    metrics = json.loads((out / F.REC_GOOD / "metrics" / f"{frame}.json").read_text())
    assert metrics["status"] == "ok"


@pytest.mark.slow
def test_hands_and_face_move_when_a_stage_optimises_them(dataset, model_file, tmp_path):
    out = tmp_path / "hands"
    optimise = '["global_orient","transl","body_pose","betas","left_hand_pose","right_hand_pose","jaw_pose"]'
    assert _fit(dataset, out, model_file, "smplify-d", "--set", f"stages.refine.optimise={optimise}",
                "--set", "stages.refine.weights.hands_face=0.1") == 0
    fit = read_fit(out / F.REC_GOOD / "results" / F.GOOD_FRAMES[0])
    assert np.abs(fit["left_hand_pose"]).max() > 0 and np.isfinite(fit["left_hand_pose"]).all()
    assert not fit["expression"].any()  # not asked for


@pytest.mark.slow
def test_a_vertex_no_face_uses_fits(tmp_path):
    """A model file whose faces skip a vertex in the middle of the list (and the last ones) fits
    with every term of fz-tsv and prox-d; the loose vertex is posed like the others."""
    from core.body.smplx_model import SMPLXBody
    from core.data import ProxDataset
    from core.fit.config import load_config
    from core.fit.fitting import fit_frame
    from core.fit.scene_prep import prepare_scene

    arrays = synthetic_smplx_arrays(seed=1)
    faces = arrays["f"]
    loose = int(faces[len(faces) // 2, 0])
    keep = (faces != loose).all(1)
    arrays["f"] = np.resize(faces[keep], faces.shape)  # same face count, vertex ``loose`` in none
    assert loose not in arrays["f"]
    model = SMPLXBody(write_synthetic_smplx(tmp_path / "SMPLX_NEUTRAL.npz", arrays))
    ds = ProxDataset(F.build_dataset(tmp_path / "prox"))
    cfg = load_config("fz-tsv", ["optim.max_iter=2", "optim.max_outer=1", "init.max_iter=3", "init.yaw_sweep_deg=90.0",
                                 "init.always_flip=false", "stages.contact.weights.sdf=100.0"])
    prep = prepare_scene(ds.load_scene(ds.scene_name(F.REC_GOOD)), calibration=ds.calibration(), sdf_dim=16)
    frame = ds.load_frame(F.REC_GOOD, F.GOOD_FRAMES[0])
    res = fit_frame(frame, prep, model, cfg)
    assert res.status == "ok", res.flags
    assert res.vertices.shape == (NUM_VERTICES, 3) and np.isfinite(res.vertices).all()
    assert np.isfinite(res.internal_points).all() and len(res.internal_points)
    # the loose vertex moved with the body (it sits near its neighbours in the template)
    near = np.argsort(np.linalg.norm(arrays["v_template"] - arrays["v_template"][loose], axis=1))[1:4]
    assert np.linalg.norm(res.vertices[near] - res.vertices[loose], axis=1).min() < 0.1


def test_volume_pairs_are_cached_in_the_user_cache(tmp_path, monkeypatch):
    """SMPL-X's volume pairs derive from the licensed file: computed on first use (with a progress
    message), then read from the engine's cache folder, never written into the repository."""
    from pathlib import Path

    from core import paths
    from core.body import volume_points

    calls = []

    def fake_pairs(vertices, faces):  # the real computation is timed by the bench, not here
        calls.append(len(vertices))
        return np.array([[0, 1], [2, 3]], np.int64)

    monkeypatch.setattr(volume_points, "compute_interpolation_pairs", fake_pairs)
    monkeypatch.setattr(paths, "_cache_dir", [tmp_path / "cache"])
    v, f = np.random.default_rng(0).normal(size=(10, 3)), np.array([[0, 1, 2]])
    told = []
    first = volume_points.cached_volume_pairs(v, f, "smplx_neutral", progress=told.append)
    again = volume_points.cached_volume_pairs(v, f, "smplx_neutral", progress=told.append)
    assert calls == [10] and np.array_equal(first, again)
    assert len(told) == 2 and "first use" in told[0]  # the first call only: computing, computed
    cached = list((tmp_path / "cache" / "volume_pairs").glob("smplx_neutral_*.npy"))
    assert len(cached) == 1
    repo = Path(__file__).resolve().parent.parent
    assert not list(repo.glob("assets/*smplx*")), "SMPL-X data must not ship"


def test_hand_face_parameter_names_agree():
    """The config's list of optimisable hand / face parameters (written out, stdlib only) is the body's."""
    from core.body.base import HAND_FACE_PARAMETERS as BODY
    from core.fit.config_schema import HAND_FACE_PARAMETERS as CONFIG

    assert BODY == CONFIG


def test_unique_edges_match_the_set_of_face_edges(anny_model):
    """The frame context's edges (``terms.unique_edges``): every undirected edge of the faces
    once, smaller index first, rows sorted; repeated faces (as in the synthetic SMPL-X file)
    and vertices in no face included."""
    import torch

    from core.fit import terms as T

    base = anny_model.faces.numpy().astype(np.int64)
    faces = np.concatenate([base, base[:50], base[:, ::-1][:20] + 5]) + 3  # repeats, flips, unused 0..2
    got = T.unique_edges(torch.as_tensor(faces)).numpy()
    want = sorted({tuple(sorted((int(f[i]), int(f[(i + 1) % 3])))) for f in faces for i in range(3)})
    assert got.tolist() == [list(e) for e in want]
    assert T.unique_edges(torch.zeros((0, 3), dtype=torch.long)).shape == (0, 2)


@pytest.mark.slow  # loads SMPL-X from the synthetic file
def test_scan_surface_follows_the_body_model(model_file, anny_model):
    """s2m matches the scan to SMPL-X's vertices (a fine mesh) but to Anny's dense surface
    (vertices, edge midpoints, face centroids); ``terms.scan_surface`` overrides the model."""
    from types import SimpleNamespace

    import torch

    from core.body.smplx_model import SMPLXBody
    from core.fit import terms as T
    from core.fit.config import load_config
    from core.fit.energy import make_context

    smplx = SMPLXBody(model_file)
    frame = SimpleNamespace(keypoints=None, scan_world=np.zeros((0, 3)))
    prep = SimpleNamespace(camera=SimpleNamespace(center_world=np.zeros(3)), mesh_raycaster=lambda: None)

    def ctx(model, *sets):
        return make_context(frame, prep, model, load_config("smplify-d", list(sets)), [], np.random.default_rng(0))

    sx, an = ctx(smplx), ctx(anny_model)
    assert sx.edges.shape == (0, 2) and sx.surface_faces.shape == (0, 3)
    v = torch.zeros(NUM_VERTICES, 3)
    assert T.dense_surface(v, sx.edges, sx.surface_faces).shape == (NUM_VERTICES, 3)
    assert len(an.edges) > anny_model.num_vertices and torch.equal(an.surface_faces, anny_model.faces)
    dense = ctx(smplx, "terms.scan_surface=dense")
    assert torch.equal(dense.edges, T.unique_edges(smplx.faces)) and len(dense.surface_faces) == len(smplx.faces)
    assert ctx(anny_model, "terms.scan_surface=vertices").edges.shape == (0, 2)


def test_the_build_tool_refuses_smplx_model_data(tmp_path):
    """A zip holding the user's SMPL-X file or data derived from it (volume pairs) is refused."""
    import importlib.util
    import zipfile
    from pathlib import Path

    tool = Path(__file__).resolve().parent.parent / "tools" / "build_extension.py"
    spec = importlib.util.spec_from_file_location("fz_build_extension_smplx", tool)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    for member in ("assets/SMPLX_NEUTRAL.npz", "assets/volume_pairs/smplx_neutral_0123abcd.npy"):
        bad = tmp_path / "bad.zip"
        with zipfile.ZipFile(bad, "w") as z:
            z.writestr("blender_manifest.toml", "")
            z.writestr("__init__.py", "")
            z.writestr(member, "")
        with pytest.raises(mod.BuildError, match="SMPL-X model data"):
            mod.check_zip(bad)
    assert not mod.licensed_model_data("core/body/smplx_model.py")  # the code that reads it ships
