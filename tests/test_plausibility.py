"""Plausible bodies only: ``core.fit.plausibility.check_body`` names what is outside the human
range, and a fit whose every hypothesis ends outside it is written with the flag
``implausible`` (never silently); one whose every hypothesis floats above the scene or has
sunk into it, with the flag ``unsupported``."""
import dataclasses

import numpy as np
import pytest
import torch

from core.fit.config import load_config
from core.fit.config_schema import PlausibilityConfig
from core.fit.plausibility import check_body, rest_height

# few iterations, one leg template, one finished start: a fit of a tiny synthetic frame
FAST = ["optim.max_iter=8", "optim.max_outer=2", "init.max_iter=15", "init.yaw_sweep_deg=90.0",
        'init.legs=["straight"]', "init.keep=1"]


def test_the_mean_body_is_plausible_and_each_way_out_is_named(anny_model):
    m = anny_model
    p = m.zero_params(1)
    cfg = PlausibilityConfig()
    assert check_body(m, p, cfg) == []
    assert 1.4 < rest_height(m, p["betas"]) < 1.8
    at_bound = {**p, "betas": torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.7, 0.0]])}   # far past the bound
    assert any("shape past" in r for r in check_body(m, at_bound, cfg))
    # a child-sized body (age phenotype at its low end) is outside a 0.9-2.2 m adult range only
    # when the range says so
    small = {**p, "betas": torch.tensor([[0.0, -0.47, 0.0, 0.0, -0.3, 0.0]])}
    h = rest_height(m, small["betas"])
    assert any("height" in r for r in check_body(m, small, PlausibilityConfig(height_range=[h + 0.1, 2.2])))
    assert not any("height" in r for r in check_body(m, small, PlausibilityConfig(height_range=[h - 0.1, 2.2])))
    knee = m.body_joint_names.index("left_knee")
    bent = {k: v.clone() for k, v in p.items()}
    bent["body_pose"][0, 3 * knee] = -1.5      # a knee bent 1.5 rad the wrong way
    assert any("limit" in r for r in check_body(m, bent, cfg))
    assert check_body(m, at_bound, PlausibilityConfig(use=False)) == []


@pytest.mark.slow
def test_a_giant_scan_gives_an_implausible_body_with_the_flag(anny_model, tmp_path):
    """A frame of a 2.6 m person (a rendered body's scan and keypoints stretched 1.6 times about
    its middle): the fit can only follow it by pushing the shape past the model's range, and
    the result says so. The same frame unstretched is not flagged."""
    from core.fit.fitting import fit_frame
    from core.fit.scene_prep import prepare_scene
    from core.synth import tiny_scenes as S

    m = anny_model
    cam = S.default_camera(distance=4.0)
    scene = S.simple_scene(table=False)
    prep = prepare_scene(scene, camera=cam, sdf_dim=32, cache_dir=tmp_path, use_cache=False)
    frame, gt = S.render_frame(m, S.standing_params(m), scene, cam, stride=6)
    cfg = load_config("smplify-d", FAST)
    normal = fit_frame(frame, prep, m, cfg)
    assert normal.status == "ok" and "implausible" not in normal.flags, normal.diagnostics

    k = 1.6
    mid = gt["vertices_world"].mean(0)
    mid[2] = 0.0                                  # stretched about the feet: it still stands on the floor
    scan = ((frame.scan_world - mid) * k + mid).astype(np.float32)
    uv_mid = cam.project_cam_np(cam.to_cam_np(mid[None]))[0][0]
    kp = frame.keypoints.copy()
    kp[:, :2] = (kp[:, :2] - uv_mid) * k + uv_mid
    giant = dataclasses.replace(frame, scan_world=scan, scan_cam=cam.to_cam_np(scan).astype(np.float32), keypoints=kp)
    # the labels as detected only: the start fitted to them mirrored can end inside the human
    # range by leaving its limbs 85-120 px off their keypoints, and a plausible body is chosen
    # before an implausible one; this case is the body that follows the giant
    res = fit_frame(giant, prep, m, load_config("smplify-d", FAST + ["init.mirror_labels=false"]))
    assert res.status == "ok"
    assert "implausible" in res.flags
    reasons = res.diagnostics["plausibility"]
    assert reasons and all(isinstance(r, str) for r in reasons)
    assert all(f["implausible"] for f in res.diagnostics["hypotheses"]["finished"])
    h = rest_height(m, torch.as_tensor(res.params["betas"]))
    assert h > rest_height(m, torch.as_tensor(normal.params["betas"]))


def test_support_flags_floating_and_sunk_bodies():
    """``check_support`` against a floor whose SDF is z: a body standing on it passes, one lifted
    20 cm floats, one pushed 15 cm through it has sunk; no scene, nothing is checked."""
    from core.fit.plausibility import check_support, support_distances

    def floor(p):
        return np.asarray(p)[:, 2]

    cfg = PlausibilityConfig()
    body = np.random.default_rng(0).uniform([-0.2, -0.1, 0.01], [0.2, 0.1, 1.7], (500, 3))
    body[0, 2] = 0.003  # a heel 3 mm above the floor
    assert check_support(body, floor, cfg) == []
    assert support_distances(body + [0, 0, 0.2], floor) == pytest.approx((0.203, 0.0))
    assert check_support(body + [0, 0, 0.1], floor, cfg) == []   # within the 15 cm float bound
    assert check_support(body + [0, 0, 0.2], floor, cfg) == ["floating: 20 cm from the nearest scene surface (> 15 cm)"]
    assert check_support(body - [0, 0, 0.153], floor, cfg) == ["sunk 15 cm into the scene (> 10 cm)"]
    assert check_support(body + [0, 0, 0.2], None, cfg) == []
    off = PlausibilityConfig(max_float=0.0, max_sink=0.0)
    assert check_support(body + [0, 0, 0.2], floor, off) == [] and check_support(body - [0, 0, 0.5], floor, off) == []


@pytest.mark.slow
def test_a_body_above_a_sunken_floor_is_unsupported_not_implausible(anny_model, tmp_path):
    """A person standing on the floor, fitted against the same room with its floor 30 cm lower:
    every hypothesis floats, so the body is written with the flag ``unsupported`` and the
    reason, and not ``implausible``: it is inside the human range."""
    from core.data.types import Scene
    from core.fit.fitting import fit_frame
    from core.fit.scene_prep import prepare_scene
    from core.synth import tiny_scenes as S

    m = anny_model
    cam = S.default_camera(distance=4.0)
    scene = S.simple_scene(table=False)
    frame, _gt = S.render_frame(m, S.standing_params(m), scene, cam, stride=6)
    sunken = Scene(name="Sunken", vertices=scene.vertices - np.float32([0.0, 0.0, 0.3]), faces=scene.faces,
                   cam2world=scene.cam2world, sdf=None, path=None)
    prep = prepare_scene(sunken, camera=cam, sdf_dim=32, cache_dir=tmp_path, use_cache=False)
    # the SDF grid of this room (a floor slab and its 10 cm padding) reads at most 10 cm: a 5 cm bound
    cfg = load_config("smplify-d", FAST + ["plausibility.max_float=0.05"])
    res = fit_frame(frame, prep, m, cfg)
    assert res.status == "ok"
    assert "unsupported" in res.flags and "implausible" not in res.flags, res.flags
    assert res.diagnostics["support"]["gap_m"] > cfg.plausibility.max_float
    assert any(r.startswith("floating") for r in res.diagnostics["plausibility"])
    assert all(f["implausible"] for f in res.diagnostics["hypotheses"]["finished"])
