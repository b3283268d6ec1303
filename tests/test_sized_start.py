"""The starts of a person smaller or larger than the mean body, or lying on a side
(``core/fit/init.py``: ``sized_betas``, ``_torso_scale``, the side postures): the heading sweep
scales each entry to the detected torso's size before scoring it, so that it compares postures,
not sizes, and the starts take the size of its best entry."""
import numpy as np
import pytest
import torch

from core.body.rotations import matrix_to_axis_angle
from core.fit import init as fit_init
from core.fit.config import load_config
from core.fit.energy import make_context
from core.fit.plausibility import rest_height
from core.synth import tiny_scenes as S

UP = np.array([0.0, 0.0, 1.0])


@pytest.mark.parametrize("scale", [0.6, 0.8, 1.2])
def test_sized_betas_give_a_body_of_the_asked_height(anny_model, scale):
    mean = rest_height(anny_model, torch.zeros(1, anny_model.num_betas))
    betas = fit_init.sized_betas(anny_model, scale)
    assert abs(rest_height(anny_model, betas) / mean - scale) < 0.01
    # younger below the mean, taller above: one phenotype moves
    assert int((betas.abs() > 0).sum()) == 1
    which = anny_model.phenotype_names[int(betas.abs().argmax())]
    assert which == ("age" if scale < 1 else "height")


def test_sized_betas_of_the_mean_size_are_the_mean_shape(anny_model):
    assert torch.equal(fit_init.sized_betas(anny_model, 1.0), torch.zeros(1, anny_model.num_betas))


def test_the_side_postures_lie_on_the_named_side():
    R0 = fit_init.facing_rotation(np.array([0.0, -1.0, 0.0]), UP)   # upright, facing -y
    for posture, left_up in (("left_side", -1.0), ("right_side", 1.0)):
        R = fit_init.posture_rotation(R0, UP, posture)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert R[:, 0] @ UP == pytest.approx(left_up, abs=1e-9)    # the body's left axis
        assert abs(R[:, 1] @ UP) < 1e-9                            # its length lies flat


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    from core.fit.scene_prep import prepare_scene

    cam, scene = S.default_camera(), S.simple_scene(table=False)
    prep = prepare_scene(scene, camera=cam, sdf_dim=40, cache_dir=tmp_path_factory.mktemp("sdf"), use_cache=False)
    return cam, scene, prep


@pytest.mark.slow
def test_a_child_lying_on_its_side_starts_on_its_side_and_child_sized(anny_model, room):
    """A child 0.65 times the mean body's height lying on its right side on the floor, its
    length across the camera's view. Scaled to the detected torso, the sweep finds a side
    posture, and its best heading also starts at about the child's size."""
    cam, scene, prep = room
    R = fit_init.posture_rotation(fit_init.facing_rotation(cam.center_world, UP), UP, "right_side")
    R = fit_init.turn_about(R, UP, np.pi / 2)
    orient = matrix_to_axis_angle(torch.as_tensor(R, dtype=torch.float32)).tolist()
    child = fit_init.sized_betas(anny_model, 0.65)
    frame, _ = S.render_frame(anny_model, S.standing_params(anny_model, betas=child, orient=orient), scene, cam,
                              stride=4)
    cfg = load_config("ours", ["init.max_iter=15"])
    ctx = make_context(frame, prep, anny_model, cfg, [], np.random.default_rng(0))
    _, info = fit_init.initialise(ctx, frame, anny_model.zero_params(1))
    assert info["sweep_best"]["posture"] in ("left_side", "right_side"), info["sweep_best"]
    assert 0.5 < info["start_scale"] < 0.8, info["start_scale"]
    mean = rest_height(anny_model, torch.zeros(1, anny_model.num_betas))
    sized = {label: rest_height(anny_model, q["betas"]) / mean for label, q, _ in info["candidates"]}
    assert {"sweep sized, straight legs", "sweep sized, seated legs"} <= set(sized), sorted(sized)
    for label, ratio in sized.items():   # the sized starts are the child's size, the others the mean's
        assert (ratio < 0.8) if label.startswith("sweep sized") else (ratio == pytest.approx(1.0)), (label, ratio)
    # without the scaled sweep, or where the caller holds the shape (a warm frame's recovery),
    # no start is sized
    for ctx_cfg, shape_free in ((["init.sweep_scaled=false"], True), ([], False)):
        c = make_context(frame, prep, anny_model, load_config("ours", ["init.max_iter=15", *ctx_cfg]), [],
                         np.random.default_rng(0))
        _, other = fit_init.initialise(c, frame, anny_model.zero_params(1), shape_free=shape_free)
        assert "start_scale" not in other
        assert not any(label.startswith("sweep sized") for label, _, _ in other["candidates"])
