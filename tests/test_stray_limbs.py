"""A cold frame's limb that misses its confident keypoints is refitted from rest
(``fitting._stray_limbs``, ``fitting._refit_stray_limbs``, ``init.refit_limb_px``)."""
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from core.body.base import BODY25_NAMES
from core.fit.config import load_config
from core.fit.fitting import _REFIT_JOINTS, _limb_at_rest, _stray_limbs
from core.synth import tiny_scenes as S


def _keypoints_of(model, params, camera) -> torch.Tensor:
    """(25, 3) the body's BODY_25 joints projected by ``camera``, confidence 0.9."""
    with torch.no_grad():
        px = camera.project(model(**params).body25[0])
    return torch.cat([px, torch.full((25, 1), 0.9)], 1)


def test_a_limb_is_stray_only_when_a_confident_end_keypoint_is_far(anny_model):
    cam, cfg = S.default_camera(), load_config("fz-tsv")
    params = S.standing_params(anny_model)
    kp = _keypoints_of(anny_model, params, cam)
    ctx = SimpleNamespace(camera=cam, keypoints=kp)
    assert _stray_limbs(ctx, anny_model, params, cfg) == []        # the body on its own keypoints
    kp[BODY25_NAMES.index("left_wrist"), 0] += 60.0                # the wrist 60 px away
    kp[BODY25_NAMES.index("right_knee"), 1] += 40.0                # the knee 40 px away
    stray = _stray_limbs(ctx, anny_model, params, cfg)
    assert [(side, limb) for side, limb, _ in stray] == [("left", "arms"), ("right", "legs")]  # largest first
    assert stray[0][2] == pytest.approx(60.0, abs=0.5) and stray[1][2] == pytest.approx(40.0, abs=0.5)
    kp[BODY25_NAMES.index("left_wrist"), 2] = cfg.init.kabsch_min_conf - 0.05   # a doubtful wrist does not count
    assert [(side, limb) for side, limb, _ in _stray_limbs(ctx, anny_model, params, cfg)] == [("right", "legs")]
    wide = load_config("fz-tsv", ["init.refit_limb_px=50"])
    assert _stray_limbs(ctx, anny_model, params, wide) == []


def test_a_refit_rests_one_side_of_the_limb_collar_included(anny_model):
    names = anny_model.body_joint_names
    params = {"body_pose": torch.full((1, 3 * len(names)), 0.3)}
    _limb_at_rest(anny_model, params, _REFIT_JOINTS["arms"], ("left",))
    pose = params["body_pose"].view(-1, 3)
    rested = {n for i, n in enumerate(names) if bool((pose[i] == 0).all())}
    assert rested == {"left_collar", "left_shoulder", "left_elbow", "left_wrist"}


def test_an_arm_left_behind_the_body_is_refitted_onto_its_keypoints(anny_model):
    """The truth raises the left arm towards the camera; the chosen body has that arm swung back
    behind the torso, its wrist far from the keypoint (a wrong minimum of the search, made by
    hand). The refit from rest is kept, with a lower choice energy, and puts the wrist near the
    truth."""
    from core.fit.energy import Energy, make_context
    from core.fit.fitting import _Finished, _refit_stray_limbs
    from core.fit.scene_prep import prepare_scene
    from core.fit.zone_schedule import ZoneSchedule

    m = anny_model
    cam, scene = S.default_camera(), S.simple_scene(table=False)
    prep = prepare_scene(scene, camera=cam, sdf_dim=40, use_cache=False)
    names = m.body_joint_names

    def posed(joints: dict) -> dict:
        bp = torch.zeros(1, 3 * len(names))
        for j, v in joints.items():
            bp[0, 3 * names.index(j):3 * names.index(j) + 3] = torch.tensor(v)
        return S.standing_params(m, body_pose=bp)

    truth = posed({"left_shoulder": [-1.0, 0.0, 0.0], "left_elbow": [-1.2, 0.0, 0.0]})
    frame, gt = S.render_frame(m, truth, scene, cam, stride=6)
    cfg = load_config("smplify-d")
    ctx = make_context(frame, prep, m, cfg, [], np.random.default_rng(0))
    timings: dict = {"stages": {}, "terms": {}, "evaluations": {}}
    zones = ZoneSchedule(None, cfg.freezone, frame, prep, timings, enabled=False)
    wrong = posed({"left_shoulder": [1.0, 0.0, 0.0], "left_elbow": [-1.2, 0.0, 0.0]})
    name, last = cfg.stage_list(True)[-1]
    energy = Energy(ctx, dict(last.weights), wrong)
    energy.refresh()
    with torch.no_grad():
        choice = float(energy())            # SMPLify-D leaves no term out of the choice
    best = _Finished(choice, "wrong arm", wrong, False, [{"name": name}], [], [], [])
    wrist = BODY25_NAMES.index("left_wrist")

    def wrist_error(params) -> float:
        with torch.no_grad():
            return float((m(**params).body25[0, wrist] - torch.as_tensor(gt["body25_world"][wrist])).norm())

    assert [(s, limb) for s, limb, _ in _stray_limbs(ctx, m, wrong, cfg)][:1] == [("left", "arms")]
    kept, diag = _refit_stray_limbs(ctx, m, cfg, best, zones, timings, ())
    print("refits:", diag, "wrist error m:", wrist_error(wrong), "->", wrist_error(kept.params))
    assert diag["left_arm"]["kept"] and kept.choice < best.choice
    assert kept.label == "wrong arm, left_arm refitted"
    assert wrist_error(kept.params) < 0.05 < 0.2 < wrist_error(wrong)
