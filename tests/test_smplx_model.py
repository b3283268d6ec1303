"""SMPLXBody against the ``smplx`` package on a synthetic model file, plus API and error tests.

The licensed SMPL-X files are never needed: ``smplx_synthetic`` writes a file with the real
array names, shapes and kinematic tree.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from smplx_synthetic import synthetic_smplx_arrays, write_synthetic_smplx  # noqa: E402

from core.body.base import BODY25_NAMES, PART_NAMES  # noqa: E402
from core.body.smplx_joints import JOINT_NAMES  # noqa: E402
from core.body.smplx_model import SMPLXBody  # noqa: E402
from core.errors import InputFileError, ParameterError  # noqa: E402

TOL = 1e-5
# SMPLify-X ``smpl_to_openpose('smplx', openpose_format='coco25')`` body part.
SMPLIFYX_BODY25 = [55, 12, 17, 19, 21, 16, 18, 20, 0, 2, 5, 8, 1, 4, 7, 56, 57, 58, 59, 60, 61,
                   62, 63, 64, 65]


@pytest.fixture(scope="module")
def arrays():
    return synthetic_smplx_arrays(seed=0)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory, arrays):
    folder = tmp_path_factory.mktemp("smplx_models")
    write_synthetic_smplx(folder / "SMPLX_NEUTRAL.npz", arrays)
    return folder


@pytest.fixture(scope="module")
def model(model_dir):
    return SMPLXBody(model_dir)


def random_params(body: SMPLXBody, batch: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """Random poses (+-0.6 rad), shapes and expressions (+-1.5), translations (+-1 m)."""
    g = torch.Generator().manual_seed(seed)
    params = {}
    for key, shape in body.param_shapes().items():
        scale = 1.0 if key == "transl" else 1.5 if key in ("betas", "expression") else 0.6
        params[key] = (torch.rand((batch,) + shape, generator=g) * 2 - 1) * scale
    return params


def smplx_reference(model_file: Path, batch: int, **kwargs):
    smplx = pytest.importorskip("smplx")
    return smplx.SMPLX(model_path=str(model_file), ext="npz", batch_size=batch, **kwargs)


# -- agreement with the smplx package --------------------------------------------------------
@pytest.mark.parametrize("config", [
    dict(use_pca=False, flat_hand_mean=False),
    dict(use_pca=True, num_pca_comps=12, flat_hand_mean=False),
    dict(use_pca=False, flat_hand_mean=True),
])
def test_matches_smplx_package(model_dir, config):
    file = model_dir / "SMPLX_NEUTRAL.npz"
    ours = SMPLXBody(file, num_betas=16, num_expression=12, **config)
    ref = smplx_reference(file, 8, num_betas=16, num_expression_coeffs=12, **config)
    params = random_params(ours, 8, seed=1)
    out = ours(**params)
    with torch.no_grad():
        expected = ref(**params)
    assert (out.vertices - expected.vertices).abs().max() < TOL
    assert (out.joints - expected.joints[:, :76]).abs().max() < TOL
    assert (out.extras["landmarks"] - expected.joints[:, 76:127]).abs().max() < TOL


def test_batch_one_matches_smplx_and_batch_rows(model, model_dir):
    ref = smplx_reference(model_dir / "SMPLX_NEUTRAL.npz", 1, use_pca=False)
    params8 = random_params(model, 8, seed=2)
    out8 = model(**params8)
    for i in (0, 5):
        params1 = {k: v[i:i + 1] for k, v in params8.items()}
        out1 = model(**params1)
        assert out1.vertices.shape == (1, 10475, 3)
        assert torch.allclose(out1.vertices[0], out8.vertices[i], atol=1e-6)
        with torch.no_grad():
            expected = ref(**params1)
        assert (out1.vertices - expected.vertices).abs().max() < TOL
        assert (out1.joints - expected.joints[:, :76]).abs().max() < TOL


def test_smplx_1_0_file_with_20_shape_components(tmp_path):
    file = write_synthetic_smplx(tmp_path / "SMPLX_MALE.npz", synthetic_smplx_arrays(3, shape_components=20))
    ours = SMPLXBody(tmp_path, gender="male", num_betas=10, num_expression=10)
    ref = smplx_reference(file, 2, num_betas=10, num_expression_coeffs=10, use_pca=False)
    params = random_params(ours, 2, seed=3)
    with torch.no_grad():
        expected = ref(**params)
    assert (ours(**params).vertices - expected.vertices).abs().max() < TOL
    with pytest.raises(ParameterError, match="num_betas"):
        SMPLXBody(file, num_betas=11)


# -- forward pass properties -----------------------------------------------------------------
def test_outputs_shapes_dtypes_and_defaults(model):
    out = model()
    assert out.vertices.shape == (1, 10475, 3) and out.vertices.dtype == torch.float32
    assert out.joints.shape == (1, len(JOINT_NAMES), 3) == (1, 76, 3)
    assert out.body25.shape == (1, 25, 3)
    zero = model(**model.zero_params(1))
    assert torch.equal(out.vertices, zero.vertices)
    assert model.faces.shape == (20908, 3) and model.faces.dtype == torch.int64
    assert set(model.param_shapes()) == {
        "global_orient", "transl", "body_pose", "betas", "left_hand_pose", "right_hand_pose",
        "jaw_pose", "leye_pose", "reye_pose", "expression"}
    assert model.param_shapes()["body_pose"] == (63,)
    assert model.param_shapes()["left_hand_pose"] == (45,)


def test_gradients_reach_every_parameter(model):
    params = {k: v.requires_grad_(True) for k, v in random_params(model, 2, seed=4).items()}
    out = model(**params)
    g = torch.Generator().manual_seed(5)
    loss = ((out.vertices * torch.randn(out.vertices.shape, generator=g)).sum()
            + (out.body25 ** 2).sum() + out.extras["landmarks"].sum())
    loss.backward()
    for key, value in params.items():
        assert value.grad is not None, key
        assert torch.isfinite(value.grad).all(), key
        assert value.grad.abs().sum() > 0, key


def test_gradient_finite_at_rest_pose(model):
    params = model.zero_params(1, requires_grad=True)
    model(**params).vertices.pow(2).sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in params.values())


def test_global_orient_rotates_about_pelvis_then_translates(model):
    rest = model().joints[0, 0]
    params = model.zero_params(1)
    params["global_orient"] = torch.tensor([[0.3, -1.2, 0.5]])
    params["transl"] = torch.tensor([[1.0, 2.0, -0.5]])
    out = model(**params)
    assert torch.allclose(out.joints[0, 0], rest + params["transl"][0], atol=1e-6)


def test_body25_rest_pose_well_defined(model):
    assert [JOINT_NAMES.index("pelvis" if n == "mid_hip" else n) for n in BODY25_NAMES] == SMPLIFYX_BODY25
    out = model()
    assert out.body25.shape == (1, 25, 3) and torch.isfinite(out.body25).all()
    assert torch.equal(out.body25, out.joints[:, SMPLIFYX_BODY25])
    b = dict(zip(BODY25_NAMES, out.body25[0]))
    assert b["left_shoulder"][0] > 0 > b["right_shoulder"][0]          # +x is the body's left
    assert b["nose"][1] > b["neck"][1] > b["mid_hip"][1] > b["left_knee"][1] > b["left_ankle"][1]
    assert b["left_big_toe"][2] > b["left_heel"][2]                    # +z forward
    # distinct points: no two keypoints collapse onto each other
    d = torch.cdist(out.body25[0], out.body25[0]) + torch.eye(25)
    assert d.min() > 1e-3


# -- pose prior support ----------------------------------------------------------------------
def _posed_joint(model, joint, axis, value, target):
    params = model.zero_params(1)
    params["body_pose"][0, 3 * model.body_joint_names.index(joint) + axis] = value
    return model(**params).joints[0, JOINT_NAMES.index(target)]


def test_bend_joints_and_limits_agree_with_anatomy(model):
    rest = model().joints[0]
    limits = model.joint_limits()
    assert limits.shape == (21, 3, 2) and limits.dtype == torch.float32
    assert (limits[..., 0] < limits[..., 1]).all()
    assert ((limits[..., 0] <= 0) & (limits[..., 1] >= 0)).all()       # rest pose allowed
    targets = {"left_elbow": "left_wrist", "right_elbow": "right_wrist",
               "left_knee": "left_ankle", "right_knee": "right_ankle"}
    bends = model.bend_joints()
    assert set(bends) == set(targets)
    for name, (j, axis, sign) in bends.items():
        assert model.body_joint_names[j] == name
        lo, hi = limits[j, axis]
        possible = -sign * 1.0                                        # sign * theta < 0
        assert (lo <= possible <= hi) and not (lo <= -possible <= hi), name
        moved = _posed_joint(model, name, axis, possible, targets[name]) - rest[JOINT_NAMES.index(targets[name])]
        if "elbow" in name:
            assert moved[2] > 0.1, name                               # hand comes forward
        else:
            assert moved[2] < -0.1, name                              # foot goes back
    # right limits mirror the left ones (x kept, y and z negated)
    names = model.body_joint_names
    for left in [n for n in names if n.startswith("left_")]:
        li, ri = limits[names.index(left)], limits[names.index(left.replace("left_", "right_"))]
        assert torch.equal(ri[0], li[0])
        assert torch.equal(ri[1:], -li[1:].flip(-1))


# -- parts -------------------------------------------------------------------------------------
def test_parts_from_skinning(model, arrays):
    assert set(model.parts) == set(PART_NAMES)
    for name, idx in model.parts.items():
        assert idx.dtype == torch.int64 and idx.numel() > 0, name
        assert 0 <= idx.min() and idx.max() < 10475, name
        assert model.part_sources[name] == "skinning"
    assert not set(model.parts["gluteus"].tolist()) & set(model.parts["thighs"].tolist())
    v = arrays["v_template"]
    assert v[model.parts["head"].numpy(), 1].min() > v[model.parts["back"].numpy(), 1].max() - 0.2
    assert (v[model.parts["gluteus"].numpy(), 2] < 0.01).all()          # seat side is the back
    assert (np.abs(v[model.parts["hands"].numpy(), 0]) > 0.6).all()     # T-pose hands out at the sides


def test_parts_from_prox_body_segments(model_dir, tmp_path):
    seg = tmp_path / "body_segments"
    seg.mkdir()
    for name, ids in {"L_Leg": [1, 2], "R_Leg": [2, 3], "L_Hand": [10], "R_Hand": [11],
                      "gluteus": [20, 21], "back": [30]}.items():
        (seg / f"{name}.json").write_text(json.dumps({"verts_ind": ids}))
    (seg / "body_mask.json").write_text(json.dumps([40, 41, 42]))   # PROX: plain list, head
    body = SMPLXBody(model_dir, body_segments_dir=seg)
    assert body.parts["legs"].tolist() == [1, 2, 3]
    assert body.parts["hands"].tolist() == [10, 11]
    assert body.parts["head"].tolist() == [40, 41, 42]
    assert body.part_sources["thighs"] == "skinning" and body.parts["thighs"].numel() > 0
    assert body.part_sources["feet"] == "skinning"
    (seg / "back.json").write_text("{not json")
    with pytest.raises(InputFileError, match="back.json"):
        SMPLXBody(model_dir, body_segments_dir=seg)
    (seg / "back.json").write_text(json.dumps({"verts_ind": [10475]}))
    with pytest.raises(InputFileError, match="outside"):
        SMPLXBody(model_dir, body_segments_dir=seg)
    with pytest.raises(InputFileError, match="nowhere"):
        SMPLXBody(model_dir, body_segments_dir=tmp_path / "nowhere")


# -- bad input ---------------------------------------------------------------------------------
def test_missing_model_file(tmp_path, model_dir):
    with pytest.raises(InputFileError, match="SMPLX_NEUTRAL.npz"):
        SMPLXBody(tmp_path)                                          # empty folder
    with pytest.raises(InputFileError, match="SMPLX_FEMALE.npz"):
        SMPLXBody(model_dir, gender="female")                        # only neutral there
    missing = tmp_path / "nope.npz"
    with pytest.raises(InputFileError) as err:
        SMPLXBody(missing)
    assert err.value.path == str(missing)


def test_not_an_npz(tmp_path):
    bad = tmp_path / "SMPLX_NEUTRAL.npz"
    bad.write_text("this is not a zip archive")
    with pytest.raises(InputFileError, match="SMPLX_NEUTRAL.npz.*npz"):
        SMPLXBody(bad)
    npy = tmp_path / "single.npy"
    np.save(npy, np.zeros(3))
    with pytest.raises(InputFileError, match="not an .npz"):
        SMPLXBody(npy)
    pkl = tmp_path / "SMPLX_NEUTRAL.pkl"
    pkl.write_bytes(b"\x80")
    with pytest.raises(InputFileError, match=r"\.npz release"):
        SMPLXBody(pkl)


def test_missing_and_misshapen_arrays(tmp_path, arrays):
    without = {k: v for k, v in arrays.items() if k != "weights"}
    file = write_synthetic_smplx(tmp_path / "a.npz", without)
    with pytest.raises(InputFileError, match=r"a\.npz.*'weights' is missing"):
        SMPLXBody(file)
    small = {"v_template": arrays["v_template"], "f": arrays["f"][:, :2]}
    file = write_synthetic_smplx(tmp_path / "b.npz", small)
    with pytest.raises(InputFileError, match=r"b\.npz.*'f' has shape \(20908, 2\), expected \(20908, 3\)"):
        SMPLXBody(file)
    smpl_like = {"v_template": arrays["v_template"][:6890]}
    file = write_synthetic_smplx(tmp_path / "c.npz", smpl_like)
    with pytest.raises(InputFileError, match="'v_template' has shape"):
        SMPLXBody(file)
    nan = dict(small, f=arrays["f"], shapedirs=np.full((10475, 3, 20), np.nan, np.float32))
    file = write_synthetic_smplx(tmp_path / "d.npz", nan)
    with pytest.raises(InputFileError, match="'shapedirs' contains NaN"):
        SMPLXBody(file)


def test_unknown_gender_and_bad_counts(model_dir):
    with pytest.raises(ParameterError, match="neutral, male, female"):
        SMPLXBody(model_dir, gender="child")
    with pytest.raises(ParameterError, match="num_pca_comps"):
        SMPLXBody(model_dir, use_pca=True, num_pca_comps=46)
    with pytest.raises(ParameterError, match="num_expression"):
        SMPLXBody(model_dir, num_expression=101)


def test_wrong_parameter_shapes(model):
    with pytest.raises(ParameterError, match="body_pose.*expected \\(B, 63\\)"):
        model(body_pose=torch.zeros(1, 69))
    with pytest.raises(ParameterError, match="left_hand_pose.*expected \\(B, 45\\)"):
        model(left_hand_pose=torch.zeros(2, 12))
    with pytest.raises(ParameterError, match="expression"):
        model(expression=torch.zeros(10))
    with pytest.raises(ParameterError, match="unknown parameter"):
        model(hand_pose=torch.zeros(1, 45))
    with pytest.raises(ParameterError, match="batch"):
        model(betas=torch.zeros(2, 10), transl=torch.zeros(3, 3))
