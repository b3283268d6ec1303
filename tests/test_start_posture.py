"""The starts of a person seen without hips (behind a desk, a table, the back of a sofa): the 2D
torso does not fix the orientation, so it is not fitted, and every posture starts
(``core/fit/init.py``: ``torso_fixes_orientation``)."""
import dataclasses

import numpy as np
import pytest
import torch

from core.body.rotations import axis_angle_to_matrix
from core.fit import init as fit_init
from core.fit.config import load_config
from core.fit.energy import make_context
from core.synth import tiny_scenes as S

HIDDEN = (8, 9, 10, 11, 12, 13, 14, 19, 20, 21, 22, 23, 24)   # BODY_25 from the mid hip down


def _keypoints(conf_of: dict) -> torch.Tensor:
    kp = torch.zeros(25, 3)
    kp[:, :2] = 100.0
    kp[:, 2] = 0.8
    for j, c in conf_of.items():
        kp[j, 2] = c
    return kp


def test_the_torso_fixes_the_orientation_only_with_both_shoulders_and_a_hip():
    assert fit_init.torso_fixes_orientation(_keypoints({}))
    assert fit_init.torso_fixes_orientation(_keypoints({9: 0.0}))            # one hip is enough
    assert not fit_init.torso_fixes_orientation(_keypoints({9: 0.0, 12: 0.0}))
    assert not fit_init.torso_fixes_orientation(_keypoints({2: 0.0}))        # one shoulder is not


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    from core.fit.scene_prep import prepare_scene

    cam, scene = S.default_camera(), S.simple_scene(table=False)
    prep = prepare_scene(scene, camera=cam, sdf_dim=40, cache_dir=tmp_path_factory.mktemp("sdf"), use_cache=False)
    return cam, scene, prep


def _context(model, room, overrides=()):
    """(frame context, frame, config) of a body standing in the room, facing the camera, its
    keypoints from the mid hip down missing, as behind a desk."""
    cam, scene, prep = room
    frame, _ = S.render_frame(model, S.standing_params(model), scene, cam, stride=6)
    kp = frame.keypoints.copy()
    kp[list(HIDDEN), 2] = 0.0
    frame = dataclasses.replace(frame, keypoints=kp)
    cfg = load_config("ours", ["init.max_iter=15", "init.yaw_sweep_deg=90.0", *overrides])
    ctx = make_context(frame, prep, model, cfg, [], np.random.default_rng(0))
    return ctx, frame, cfg


def _up(params: dict, up) -> float:
    """The cosine between a start's body up (canonical +y) and the world's up."""
    R = axis_angle_to_matrix(params["global_orient"])[0].numpy()
    return float(R[:, 1] @ np.asarray(up))


@pytest.mark.slow
def test_a_person_seen_without_hips_starts_in_every_posture(anny_model, room):
    ctx, frame, cfg = _context(anny_model, room)
    up = cfg.init.world_up
    _, info = fit_init.initialise(ctx, frame, anny_model.zero_params(1))
    ups = {label: _up(q, up) for label, q, _ in info["candidates"]}
    # both postures start, the upright one kept upright (the orientation is not fitted to two
    # shoulders)
    assert any(abs(u) < 0.3 for u in ups.values()) and any(u > 0.95 for u in ups.values()), ups
    assert all(abs(u) < 0.3 or u > 0.95 for u in ups.values()), ups
    # as before: one posture only, the sweep's (uncentred, the sweep prefers lying)
    ctx, frame, cfg = _context(anny_model, room, overrides=["init.orient_needs_hip=false", "init.sweep_centred=false"])
    _, info = fit_init.initialise(ctx, frame, anny_model.zero_params(1))
    assert all(abs(_up(q, up)) < 0.3 for _, q, _ in info["candidates"])


@pytest.mark.slow
def test_a_person_seen_without_hips_is_fitted_from_an_upright_start(anny_model, room):
    from core.fit.fitting import fit_frame

    fast = ["optim.max_iter=8", "optim.max_outer=2"]

    def body_up(overrides):
        ctx, frame, cfg = _context(anny_model, room, overrides=fast + overrides)
        res = fit_frame(frame, room[2], anny_model, cfg)
        assert res.status == "ok"
        return _up({k: torch.as_tensor(v) for k, v in res.params.items()}, cfg.init.world_up), res

    up, res = body_up([])
    # the truth stands upright (1.0): the centred sweep starts upright, and the race keeps it
    assert res.stages[0]["sweep_best"]["posture"] == "upright"
    assert "supine" not in res.diagnostics["hypotheses"]["chosen"]
    assert up > 0.5, up
    # the uncentred sweep prefers lying; the upright posture starts as well, and the race with
    # the depth prefers it
    up, res = body_up(["init.sweep_centred=false"])
    assert res.diagnostics["hypotheses"]["chosen"].startswith("sweep upright")
    assert up > 0.5, up
    # from the sweep's lying posture alone, with the first stage's root fixed (as when these
    # starts were added), the body ends upside down or on its side (with the root free, the
    # first stage turns this one upright from the lying start as well)
    up_before, _ = body_up(["init.orient_needs_hip=false", "init.sweep_centred=false",
                            "stages.body.optimise_with_scan=[]"])
    assert up_before < 0.5, up_before


@pytest.mark.slow
def test_the_sweep_scores_postures_with_their_torsos_centred_on_the_keypoints(anny_model, room):
    """Only the upper body seen: the scan's mean (the depth target, where a sweep entry puts its
    root) lies near the chest. Left there, an upright body's shoulders project far above their
    keypoints and the sweep prefers a body lying towards the camera; moved across the view until
    its 2D torso centres on the detected one, the upright body, the truth, wins."""
    postures = {}
    for centred in (False, True):
        ctx, frame, cfg = _context(anny_model, room, overrides=[f"init.sweep_centred={str(centred).lower()}"])
        _, info = fit_init.initialise(ctx, frame, anny_model.zero_params(1))
        postures[centred] = info["sweep_best"]["posture"]
    assert postures == {False: "supine", True: "upright"}, postures


def test_centring_a_start_puts_its_projected_torso_on_the_detected_one(anny_model, room):
    cam, _, _ = room
    ctx, frame, cfg = _context(anny_model, room)
    # a start 40 cm to the side of the body, 30 cm lower and 30 cm further away
    start = np.array([0.4, 0.3, 0.6])
    R = fit_init.facing_rotation(cam.center_world - start, cfg.init.world_up)
    p = fit_init._init_params(anny_model, R, start, anny_model.zero_params(1))
    fit_init._centre_on_torso(ctx, p)
    kp = ctx.keypoints.numpy()
    ok = [j for j in fit_init.TORSO if kp[j, 2] > 0]
    with torch.no_grad():
        uv = cam.project(anny_model(**p).body25[0]).numpy()
    assert np.linalg.norm(uv[ok].mean(0) - kp[ok, :2].mean(0)) < 2.0
