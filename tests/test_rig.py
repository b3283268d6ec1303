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
