"""Body-model behaviour shared by all models, checked on Anny (SMPL-X: test_smplx_model.py)."""
import numpy as np
import pytest
import torch

from core.body.base import BODY25_NAMES, PART_NAMES, BodyModel
from core.body.pose_prior import bending_prior, pose_prior
from core.body.volume_points import internal_points
from core.errors import ParameterError


def _k(out, name):
    return out.body25[0, BODY25_NAMES.index(name)]


def test_shapes_and_dtype(anny_model):
    m = anny_model
    for B in (1, 8):
        out = m(**m.zero_params(B))
        assert out.vertices.shape == (B, m.num_vertices, 3)
        assert out.body25.shape == (B, 25, 3)
        assert out.joints.shape[0] == B and out.joints.shape[2] == 3
        assert out.vertices.dtype == torch.float32
    assert m.faces.dtype == torch.int64 and m.faces.shape[1] == 3
    assert int(m.faces.max()) < m.num_vertices
    assert set(PART_NAMES) <= set(m.parts)
    for name in PART_NAMES:
        assert len(m.parts[name]) > 10, name


def test_rest_pose_body25_is_anatomical(anny_model):
    out = anny_model()
    y = lambda n: float(_k(out, n)[1])  # noqa: E731  canonical: y up
    x = lambda n: float(_k(out, n)[0])  # noqa: E731  +x = the body's left
    assert y("nose") > y("neck") > y("mid_hip") > y("left_knee") > y("left_ankle")
    for side in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle", "eye", "ear"):
        assert x(f"left_{side}") > 0.02 > -0.02 > x(f"right_{side}"), side
    # the nose is in front (+z) of the neck; the body is 1.5-1.9 m tall
    assert float(_k(out, "nose")[2]) > float(_k(out, "neck")[2])
    h = float(out.vertices[0, :, 1].max() - out.vertices[0, :, 1].min())
    assert 1.5 < h < 1.9


def test_gradients_reach_every_parameter(anny_model):
    m = anny_model
    p = m.zero_params(2, requires_grad=True)
    with torch.no_grad():
        p["body_pose"].add_(0.1)
        p["betas"].add_(0.05)
    out = m(**p)
    (out.vertices.square().sum() + out.body25.square().sum()).backward()
    for k, v in p.items():
        assert v.grad is not None and torch.isfinite(v.grad).all() and v.grad.abs().sum() > 0, k


def test_the_shape_tangent_is_exact_at_its_shape_and_first_order_near_it(anny_model):
    m = anny_model
    torch.manual_seed(0)
    p = {k: torch.randn_like(v) * 0.2 for k, v in m.zero_params(1).items()}
    p["betas"] = torch.tensor([[0.1, -0.2, 0.05, 0.2, -0.1, 0.15]])
    tangent = m.shape_tangent(p["betas"])

    def body_and_shape_gradient(tangent):
        q = {k: v.clone().requires_grad_(True) for k, v in p.items()}
        out = m(**q, tangent=tangent) if tangent is not None else m(**q)
        (out.vertices.square().sum() + out.body25.square().sum()).backward()
        return out.vertices.detach(), q["betas"].grad

    exact_v, exact_g = body_and_shape_gradient(None)
    tangent_v, tangent_g = body_and_shape_gradient(tangent)
    assert torch.equal(exact_v, tangent_v)   # its value at its own shape is the rest model itself
    # the central differences' gradient, to their float32 precision
    assert torch.allclose(tangent_g, exact_g, rtol=1e-3, atol=0.05)
    # away from its shape the error grows with the square of the step: a first-order model
    errors = []
    for step in (0.005, 0.01):
        with torch.no_grad():
            moved = dict(p, betas=p["betas"] + step)
            errors.append(float((m(**moved).vertices - m(**moved, tangent=tangent).vertices).abs().max()))
    assert errors[0] < 1e-4 and errors[1] < 4e-4
    # the base class's default: a model whose shape is cheap as it is (SMPL-X) has none
    assert BodyModel.shape_tangent(m, p["betas"]) is None

def test_global_orient_and_transl(anny_model):
    m = anny_model
    p = m.zero_params(1)
    base = m(**p).vertices
    p["transl"] = torch.tensor([[1.0, 2.0, 3.0]])
    assert torch.allclose(m(**p).vertices, base + p["transl"], atol=1e-5)
    p = m.zero_params(1)
    p["global_orient"] = torch.tensor([[0.0, np.pi, 0.0]])  # turn round about the vertical
    nose = _k(m(**p), "nose")
    assert nose[2] < _k(m(), "nose")[2] - 0.1  # the nose now points to -z


def test_knee_and_hip_directions(anny_model):
    m = anny_model
    J = m.body_joint_names
    ankle0 = _k(m(), "left_ankle")

    def ankle(joint, rv):
        p = m.zero_params(1)
        p["body_pose"][0, 3 * J.index(joint):3 * J.index(joint) + 3] = torch.tensor(rv)
        return _k(m(**p), "left_ankle") - ankle0

    assert ankle("left_knee", [0.8, 0, 0])[2] < -0.1  # knee flexion: foot goes backward
    assert ankle("left_hip", [-0.8, 0, 0])[2] > 0.2  # hip flexion: leg goes forward
    limits = m.joint_limits()
    kj = J.index("left_knee")
    assert limits[kj, 0, 1] > 2.0 and limits[kj, 0, 0] > -0.2


def test_pose_prior_and_bending(anny_model):
    m = anny_model
    J = m.body_joint_names
    lim = m.joint_limits()
    zero = m.zero_params(1)["body_pose"]
    bent = zero.clone()
    bent[0, 3 * J.index("left_knee")] = 1.5  # allowed flexion
    hyper = zero.clone()
    hyper[0, 3 * J.index("left_knee")] = -1.0  # impossible hyper-extension
    assert pose_prior(zero, lim) == 0
    assert pose_prior(hyper, lim) > 10 * pose_prior(bent, lim) / 1.5**2  # limit term dominates
    b = m.bend_joints()
    assert bending_prior(hyper, b) > bending_prior(bent, b)


def test_the_seated_prior_pulls_each_leg_to_the_nearer_of_rest_and_seated(anny_model):
    from core.fit.energy import seated_leg_mode

    m = anny_model
    J = m.body_joint_names
    lim = m.joint_limits()
    legs, modes = seated_leg_mode(m)
    assert legs.tolist() == [[J.index("left_hip"), J.index("left_knee")], [J.index("right_hip"), J.index("right_knee")]]

    def pose(left: float, right: float, elbow: float = 0.0):
        """Hips flexed by -x, knees by +x radians (1.5: the seated start), one elbow bent."""
        p = m.zero_params(1)["body_pose"].clone()
        for side, a in (("left", left), ("right", right)):
            p[0, 3 * J.index(f"{side}_hip")] = -a
            p[0, 3 * J.index(f"{side}_knee")] = a
        p[0, 3 * J.index("left_elbow") + 1] = elbow
        return p

    mixed = lambda p: float(pose_prior(p, lim, leg_modes=modes, leg_joints=legs))  # noqa: E731
    rest_only = lambda p: float(pose_prior(p, lim))  # noqa: E731
    assert rest_only(pose(1.5, 1.5)) == pytest.approx(4 * 1.5**2)
    assert mixed(pose(1.5, 1.5)) == pytest.approx(0.0, abs=1e-6)    # seated costs as little as rest
    assert mixed(pose(1.5, 0.0)) == pytest.approx(0.0, abs=1e-6)    # each leg picks its own mode
    # a leg between the two is pulled to the nearer: 0.5 rad from rest, or 0.5 rad from seated
    assert mixed(pose(0.5, 0.0)) == pytest.approx(2 * 0.5**2, abs=1e-5)
    assert mixed(pose(1.0, 0.0)) == pytest.approx(2 * 0.5**2, abs=1e-5)
    # joints other than the legs keep the pull to rest
    assert mixed(pose(1.5, 1.5, elbow=0.4)) == pytest.approx(rest_only(pose(0.0, 0.0, elbow=0.4)), abs=1e-5)


def test_bad_parameters_give_clear_errors(anny_model):
    m = anny_model
    with pytest.raises(ParameterError, match="body_pose"):
        m(body_pose=torch.zeros(1, 5))
    with pytest.raises(ParameterError, match="batch"):
        m(body_pose=torch.zeros(2, 3 * m.num_body_joints), betas=torch.zeros(3, m.num_betas))
    with pytest.raises(ParameterError, match="unknown"):
        m.check_params({"pose": torch.zeros(1, 3)})


def test_internal_points_inside_template(anny_model):
    """Interior interpolation points (k = 1..6 of 8) lie inside the closed template; also on
    other body shapes than the one the pairs were built on."""
    import igl

    m = anny_model
    hf = set(m.parts["hands"].tolist()) | set(m.parts["feet"].tolist())
    pairs = m.volume_pairs
    keep = torch.tensor([not (int(a) in hf or int(b) in hf) for a, b in pairs])
    fractions = []
    for betas in (torch.zeros(1, m.num_betas), torch.tensor([[0.4, -0.3, 0.4, 0.45, -0.4, 0.3]]), torch.tensor([[-0.4, 0.4, -0.4, -0.4, 0.4, -0.3]])):
        with torch.no_grad():
            v = m(betas=betas).vertices
        pts = internal_points(v, pairs)[0].reshape(len(pairs), -1, 3)[keep][:, 1:-1].reshape(-1, 3)
        w = igl.fast_winding_number(v[0].double().numpy(), m.faces.numpy(), pts.double().numpy())
        fractions.append(float((np.asarray(w) > 0.5).mean()))
    print("inside fractions (mean shape, two extreme shapes):", fractions)
    assert min(fractions) > 0.95
    assert len(pairs) > 300


def test_internal_points_differentiable(anny_model):
    m = anny_model
    p = m.zero_params(1, requires_grad=True)
    pts = internal_points(m(**p).vertices, m.volume_pairs)
    pts.sum().backward()
    assert p["body_pose"].grad.abs().sum() > 0
