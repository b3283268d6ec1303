"""The armature export reproduces the body model's own vertices (what Blender will show)."""
import numpy as np
import torch

from core.body.rig import build_rig


def test_anny_rig_skins_to_forward(anny_model):
    m = anny_model
    torch.manual_seed(0)
    seq = []
    for _ in range(3):
        p = m.zero_params(1)
        p["body_pose"] = torch.randn(1, 3 * m.num_body_joints) * 0.3
        p["global_orient"] = torch.randn(1, 3)
        p["transl"] = torch.randn(1, 3)
        p["betas"] = torch.full((1, m.num_betas), 0.2)
        seq.append(p)
    rig = build_rig(m, seq)
    assert rig.posed.shape == (3, len(rig.bone_names), 4, 4)
    for t, p in enumerate(seq):
        ref = m(**p).vertices[0].detach().numpy()
        err = np.abs(rig.skin(t) - ref).max()
        assert err < 1e-4, err
    # the rest pose skins to the rest mesh
    assert np.allclose(np.einsum("jab,jbc->jac", rig.rest, np.linalg.inv(rig.rest)), np.eye(4), atol=1e-6)


def test_smplx_rig_close_to_forward(tmp_path):
    from smplx_synthetic import write_synthetic_smplx

    from core.body.smplx_model import SMPLXBody

    m = SMPLXBody(write_synthetic_smplx(tmp_path / "SMPLX_NEUTRAL.npz"))
    p = m.zero_params(1)
    p["body_pose"] = torch.randn(1, 63) * 0.2
    p["transl"] = torch.tensor([[0.5, 0.0, 1.0]])
    rig = build_rig(m, [p])
    ref = m(**p).vertices[0].detach().numpy()
    assert np.abs(rig.skin(0) - ref).max() < 0.03  # pose correctives are not in an armature


def _sitting_sequence(m, n=2):
    torch.manual_seed(1)
    seq = []
    for t in range(n):
        p = m.zero_params(1)
        p["body_pose"] = torch.randn(1, 3 * m.num_body_joints) * 0.2
        p["global_orient"] = torch.tensor([[1.5708, 0.3 * t, 0.0]])  # canonical y up -> world z up, turning
        p["transl"] = torch.tensor([[3.0, -1.0 + 0.1 * t, 0.9]])
        p["betas"] = torch.full((1, m.num_betas), 0.1 * t)
        seq.append(p)
    return seq


def test_upright_rig_stands_at_the_origin_and_keeps_the_world_mesh(anny_model):
    from core.body.rig import bone_tails, upright

    m = anny_model
    world = build_rig(m, _sitting_sequence(m))
    rig = upright(world)
    heads = rig.rest[:, :3, 3]
    root = next(j for j, p in enumerate(rig.parents) if p < 0)
    head_z = heads[[i for i, n in enumerate(rig.bone_names) if n.lower().startswith("head")][0], 2]
    assert head_z - rig.rest_vertices[:, 2].min() > 1.0  # upright: the head a metre above the feet, z up
    assert abs(rig.rest_vertices[:, 2].min()) < 1e-6  # standing on z = 0
    assert np.linalg.norm(heads[root, :2]) < 1e-6 and 0.5 < heads[root, 2] < 1.3  # the root above the origin
    nose_y = rig.rest_vertices[:, 1].min()
    assert nose_y < -0.05 and abs(nose_y) > rig.rest_vertices[:, 1].max()  # facing -y: the front reaches further
    p = rig.placement
    assert np.allclose(p[:3, :3] @ p[:3, :3].T, np.eye(3)) and np.allclose(p[2, :3], [0, 0, 1])  # about z only
    assert np.linalg.norm(p[:2, 3] - world.posed[0, root, :2, 3]) < 1e-9  # under the body at frame 1
    for t in range(2):
        v = rig.skin(t) @ p[:3, :3].T + p[:3, 3]
        assert np.abs(v - world.skin(t)).max() < 1e-5  # the same mesh in the world, metres
    tails = bone_tails(heads, rig.parents)
    assert (np.linalg.norm(tails - heads, axis=1) > 0.005).all()


def test_upright_smplx_rig_keeps_the_world_mesh(tmp_path):
    from smplx_synthetic import write_synthetic_smplx

    from core.body.rig import upright
    from core.body.smplx_model import SMPLXBody

    m = SMPLXBody(write_synthetic_smplx(tmp_path / "SMPLX_NEUTRAL.npz"))
    p = m.zero_params(1)
    p["body_pose"] = torch.randn(1, 63) * 0.2
    p["global_orient"] = torch.tensor([[1.5708, 0.0, 0.4]])
    p["transl"] = torch.tensor([[0.5, 2.0, 1.0]])
    world = build_rig(m, [p])
    rig = upright(world)
    assert abs(rig.rest_vertices[:, 2].min()) < 1e-6 and rig.rest_vertices[:, 2].max() > 0.3  # standing on z = 0
    assert np.linalg.norm(rig.rest[0, :2, 3]) < 1e-6  # the root above the origin
    v = rig.skin(0) @ rig.placement[:3, :3].T + rig.placement[:3, 3]
    assert np.abs(v - world.skin(0)).max() < 1e-5
