"""Known-answer tests of ``fit_frame`` on synthetic frames rendered from a posed Anny body (tiny
iteration caps so the file runs in well under a minute)."""
import numpy as np
import pytest
import torch

from core.fit.config import load_config
from core.fit.fitting import fit_frame, fit_frame_in_sequence
from core.fit.scene_prep import prepare_scene
from core.metrics import v2v
from core.synth import tiny_scenes as S

# Every test here fits a body: the edit-test loop (make test-fast) leaves them to make test.
pytestmark = pytest.mark.slow

FAST = ["optim.max_iter=8", "optim.max_outer=2", "init.max_iter=15", "init.always_flip=false", "init.yaw_sweep_deg=90.0"]


@pytest.fixture(scope="module")
def setup(anny_model, tmp_path_factory):
    cache = tmp_path_factory.mktemp("sdf")
    cam = S.default_camera()
    scene = S.simple_scene(table=True)
    prep = prepare_scene(scene, camera=cam, sdf_dim=40, cache_dir=cache, use_cache=False)
    m = anny_model
    bp = torch.zeros(1, 3 * m.num_body_joints)
    names = m.body_joint_names
    for j, v in (("left_shoulder", [0.0, 0.0, -0.3]), ("right_elbow", [-0.5, 0.5, 0.0]), ("left_knee", [0.3, 0, 0])):
        bp[0, 3 * names.index(j):3 * names.index(j) + 3] = torch.tensor(v)
    params = S.standing_params(m, body_pose=bp, betas=torch.tensor([[0.1, 0, 0, 0, 0.1, 0]]))
    frame, gt = S.render_frame(m, params, scene, cam, stride=6)
    return m, scene, cam, prep, frame, gt


def test_smplify_d_recovers_a_known_body(setup):
    m, scene, cam, prep, frame, gt = setup
    res = fit_frame(frame, prep, m, load_config("smplify-d", FAST))
    assert res.status == "ok" and "diverged" not in res.flags
    err = v2v(res.vertices, gt["vertices_world"])
    assert err < 80.0, err  # legs behind the table pull SMPLify-D's m2s: it stays loose
    assert set(res.params) == {"global_orient", "transl", "body_pose", "betas"}
    assert res.timings["stages"]["init"] > 0 and "s2m" in res.timings["terms"]


def test_ours_recovers_a_known_body_behind_a_table(setup):
    m, scene, cam, prep, frame, gt = setup
    res = fit_frame(frame, prep, m, load_config("ours", FAST + ["optim.max_outer=1"]))
    assert res.status == "ok" and "diverged" not in res.flags, res.flags
    err = v2v(res.vertices, gt["vertices_world"])
    assert err < 40.0, err
    for k in ("pm", "pm_sq", "nc", "vnc"):
        assert np.isfinite(res.metrics[k])
    assert {"fz", "sv2m", "m2sv", "contact"} <= set(res.timings["terms"])
    assert res.internal_points.shape == (len(m.volume_pairs) * 8, 3)
    # warm start from the fit: only the warm-start stages run, the answer stays put
    warm = fit_frame(frame, prep, m, load_config("ours", FAST + ['warm_start.stages=["contact"]', "warm_start.max_outer=1"]),
                     init=res.torch_params())
    assert "init" not in warm.timings["stages"] and warm.timings.get("warm_start")
    assert v2v(warm.vertices, gt["vertices_world"]) < err + 10.0


def test_flip_test_on_a_side_view_keeps_the_better_orientation(setup):
    from core.fit import init as I
    from core.fit.energy import make_context
    from core.fit.fitting import _compute_tsv

    m, scene, cam, prep, _, _ = setup
    side = S.standing_params(m, orient=(1.2092, 1.2092, 1.2092))  # canonical -> world, facing +x
    frame, gt = S.render_frame(m, side, scene, cam, stride=6)
    kp = frame.keypoints
    assert np.linalg.norm(kp[2, :2] - kp[5, :2]) < 25.0  # shoulders overlap in 2D
    cfg = load_config("ours", FAST)
    ctx = make_context(frame, prep, m, cfg, [], np.random.default_rng(0))
    _compute_tsv(ctx, frame, prep, cfg, np.random.default_rng(0))
    p, info = I.initialise(ctx, frame, m.zero_params(1))
    assert info["flip_tested"]
    starts = {t["start"]: t["loss"] for t in info["starts"]}
    assert "sweep turned, straight legs" in starts and info["loss"] == min(starts.values())
    assert [c[0] for c in info["candidates"]][0] == info["chosen"]
    # the chosen body faces the true way (its forward axis within 90 degrees of the truth)
    from core.body.rotations import axis_angle_to_matrix

    fwd = axis_angle_to_matrix(p["global_orient"])[0, :, 2]
    true_fwd = axis_angle_to_matrix(side["global_orient"])[0, :, 2]
    assert float(fwd @ true_fwd) > 0.0


def _copy_frame(frame, **changes):
    import dataclasses

    return dataclasses.replace(frame, **changes)


def test_bad_frames_give_flags_not_crashes(setup):
    m, scene, cam, prep, frame, gt = setup
    cfg = load_config("smplify-d", FAST + ["stages.*.max_outer=1", "stages.*.max_iter=4", "init.max_iter=5"])
    empty = np.zeros((0, 3), np.float32)
    nothing = fit_frame(_copy_frame(frame, keypoints=None, scan_world=empty, scan_cam=empty,
                                    flags=["no_keypoints", "empty_scan"]), prep, m, cfg)
    assert nothing.status == "failed" and "failed" in nothing.flags
    assert np.isfinite(nothing.vertices).all()
    depth_only = fit_frame(_copy_frame(frame, keypoints=None, flags=["no_keypoints"]), prep, m, cfg)
    assert depth_only.status == "ok" and "no_2d" in depth_only.flags
    kp = frame.keypoints.copy()
    kp[:10] = np.nan
    no_depth = fit_frame(_copy_frame(frame, keypoints=kp, scan_world=empty, scan_cam=empty), prep, m, cfg)
    assert no_depth.status == "ok" and "no_depth" in no_depth.flags
    assert np.isfinite(no_depth.vertices).all()
    far = _copy_frame(frame, scan_world=frame.scan_world + np.float32([0.0, 30.0, 0.0]), keypoints=None)
    res = fit_frame(far, prep, m, cfg)
    assert "outside_scene" in res.flags


def test_nan_in_a_term_is_caught_and_flagged(setup, monkeypatch):
    from core.fit import terms as T

    m, scene, cam, prep, frame, gt = setup
    real = T.s2m
    calls = [0]

    def poisoned(*a, **k):
        calls[0] += 1
        v = real(*a, **k)
        return v * float("nan") if calls[0] > 5 else v

    monkeypatch.setattr(T, "s2m", poisoned)
    res = fit_frame(frame, prep, m, load_config("smplify-d", FAST))
    assert "diverged" in res.flags
    assert all(np.isfinite(v).all() for v in res.params.values()) and np.isfinite(res.vertices).all()


def test_init_race_and_warm_start_freeze(setup):
    """``init.screen_iter``: every start runs a few iterations, the ``init.keep`` best run the
    whole schedule and the lowest final energy wins; a warm-started frame with
    ``warm_start.freeze = [betas]`` keeps the shape exactly."""
    m, scene, cam, prep, frame, gt = setup
    cfg = load_config("smplify-d", FAST + ["init.always_flip=true", "init.screen_iter=3", "init.keep=2"])
    res = fit_frame(frame, prep, m, cfg)
    assert res.status == "ok" and np.isfinite(res.vertices).all()
    hyp = res.diagnostics["hypotheses"]
    labels = {r["start"] for r in hyp["raced"]}
    assert {"sweep, straight legs", "sweep turned, straight legs", "sweep, seated legs"} <= labels
    # the two best with the labels as detected, and the best with them mirrored (keypoint_labels.py),
    # each finished or stopped after the first stage far behind (init.prune_ratio)
    kept = [f["start"] for f in hyp["finished"]] + [p["start"] for p in hyp.get("pruned", [])]
    assert len(kept) == 3 and sum("mirrored labels" in k for k in kept) == 1
    assert all(p["after"] == "body" and p["ratio"] > cfg.init.prune_ratio for p in hyp.get("pruned", []))
    choice = {f["start"]: f["choice"] for f in hyp["finished"]}
    weighed = {k: v / cfg.init.mirror_energy_ratio if "mirrored labels" in k else v for k, v in choice.items()}
    assert weighed[hyp["chosen"]] == min(weighed.values())
    # the chosen one's stages are the ones kept; SMPLify-D has no contact term to leave out
    chosen = next(f for f in hyp["finished"] if f["start"] == hyp["chosen"])
    assert res.stages[-1]["losses"][-1] == chosen["loss"] == chosen["choice"] == res.stages[-1]["choice"]
    # every finished start's choice energy after each of its stages, and its labelling
    assert chosen["stage_choices"] == {r["name"]: r["choice"] for r in res.stages if r["name"] in chosen["stage_choices"]}
    assert all(f["mirrored"] == ("mirrored labels" in f["start"]) for f in hyp["finished"])
    # the standing body: the straight-legged start wins, and the fit is close to the truth
    assert hyp["chosen"].endswith("straight legs")
    assert v2v(res.vertices, gt["vertices_world"]) < 80.0
    warm = fit_frame(frame, prep, m, load_config("smplify-d", FAST), init=res.torch_params())
    assert warm.timings.get("warm_start") and np.array_equal(warm.params["betas"], res.params["betas"])


def test_a_sequence_builds_the_next_frames_free_zone_ahead_and_fits_as_without_it(setup):
    m, scene, cam, prep, frame, gt = setup
    cfg = load_config("ours", FAST + ["optim.max_outer=1", "warm_start.max_outer=1", "freezone.reuse_within=10.0"])
    nxt = _copy_frame(frame, index=frame.index + 1)
    first, zone = fit_frame_in_sequence(frame, prep, m, cfg, next_frame=nxt)
    assert zone is not None and zone.frame is nxt
    # the next fit takes it for its first FZ stage (built from this fit's final body)
    warm, _ = fit_frame_in_sequence(nxt, prep, m, cfg, init=first.torch_params(), zone=zone)
    assert "scene_freezone" in warm.timings["background"] and "scene_freezone" not in warm.timings["stages"]
    # and fits exactly as a fit that was handed nothing (a resumed run): it builds the same zone
    alone = fit_frame(nxt, prep, m, cfg, init=first.torch_params())
    assert np.array_equal(alone.vertices, warm.vertices)
    # a fit of another frame ignores it; without prefetch nothing is built ahead
    other, _ = fit_frame_in_sequence(frame, prep, m, cfg, init=first.torch_params(), zone=zone)
    assert np.array_equal(other.vertices, fit_frame(frame, prep, m, cfg, init=first.torch_params()).vertices)
    off, off_zone = fit_frame_in_sequence(frame, prep, m, load_config("ours", FAST + ["optim.max_outer=1",
                                                                                      "freezone.prefetch=false"]),
                                          next_frame=nxt)
    assert off_zone is None and "background" not in off.timings
    # a method without an FZ term never builds a zone, prefetch or not
    _, none = fit_frame_in_sequence(frame, prep, m, load_config("prox-d", FAST + ["optim.max_outer=1"]), next_frame=nxt)
    assert none is None


def test_a_toy_term_takes_one_function_and_one_config_line(setup):
    """A term registered in a test and weighted by one override: the fit obeys it."""
    from core.errors import ParameterError
    from core.fit.term_registry import register_term, unregister_term

    m, scene, cam, prep, frame, gt = setup
    lift = float(gt["joints_world"][0, 2]) + 0.5

    @register_term("toy_lift")
    def toy_lift(ev):  # squared distance of the root joint's height from ``lift`` metres, m^2
        return (ev.joints[0, 2] - lift) ** 2

    try:
        res = fit_frame(frame, prep, m, load_config("smplify-d", FAST + ["stages.*.weights.toy_lift=1e7"]))
        assert "toy_lift" in res.timings["terms"]
        assert float(res.joints[0, 2]) == pytest.approx(lift, abs=0.05)
    finally:
        unregister_term("toy_lift")
    with pytest.raises(ParameterError, match="unknown term"):
        load_config("smplify-d", ["stages.body.weights.toy_lift=1.0"])


def test_a_warm_frame_that_went_wrong_is_recovered_from_a_fresh_start(setup):
    """A warm start 1.2 m to the side and turned half round (as after a failed previous frame):
    the warm fit cannot leave it, its keypoints stay far off, so the frame is fitted from fresh
    starts as well, with the previous shape held; the fresh fit's lower energy wins and the
    frame says so. A good warm start is left alone."""
    from core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
    from core.fit.init import turn_about

    m, scene, cam, prep, frame, gt = setup
    # without the support check: it is not what this test is about (support has tests of its
    # own), and after these few iterations a fresh fit's body can end near a floating limit,
    # where which side of it it ends depends on the CPU's rounding
    cfg = load_config("smplify-d", FAST + ['init.legs=["straight"]', "init.keep=1", "plausibility.max_float=0.0"])
    good = fit_frame(frame, prep, m, cfg)
    bad = good.torch_params()
    R = axis_angle_to_matrix(bad["global_orient"])[0].numpy().astype(np.float64)
    bad["global_orient"] = matrix_to_axis_angle(torch.as_tensor(turn_about(R, [0, 0, 1]), dtype=torch.float32))[None]
    bad["transl"] = bad["transl"] + torch.tensor([[1.2, 0.0, 0.0]])
    res = fit_frame(frame, prep, m, cfg, init=bad)
    rec = res.diagnostics["recovery"]
    assert rec["why"] and rec["recovered"] and rec["cold_loss"] < rec["warm_loss"]
    assert "recovered" in res.flags
    assert np.array_equal(res.params["betas"], good.params["betas"])   # the previous shape held
    assert v2v(res.vertices, gt["vertices_world"]) < 80.0
    fine = fit_frame(frame, prep, m, cfg, init=good.torch_params())
    assert "recovery" not in fine.diagnostics and "recovered" not in fine.flags


def test_the_first_stage_moves_the_root_only_where_there_is_a_scan(setup):
    """``optimise_with_scan``: SMPLify-D's body stage (shared by the three methods) also
    optimises the translation when the frame has a scan, whose depth terms place the body; a
    frame without one keeps the start's root (only the 2D keypoints would move it, along the
    camera ray)."""
    from dataclasses import replace

    from core.fit.energy import make_context
    from core.fit.fitting import _run_stage

    m, scene, cam, prep, frame, gt = setup
    cfg = load_config("smplify-d", FAST)
    st = cfg.stages["body"]
    assert st.optimise_with_scan == ["transl"] and "transl" not in st.optimise
    truth = {k: torch.as_tensor(gt[k]) for k in ("global_orient", "transl", "body_pose", "betas")}
    start = {k: v.clone() for k, v in truth.items()}
    start["transl"] = start["transl"] + torch.tensor([[0.08, 0.0, 0.0]])   # 8 cm off, sideways
    no_scan = replace(frame, scan_cam=np.zeros((0, 3), np.float32), scan_world=np.zeros((0, 3), np.float32))
    moved = {}
    for name, fr in (("scan", frame), ("no scan", no_scan)):
        ctx = make_context(fr, prep, m, cfg, [], np.random.default_rng(0))
        assert (ctx.scan_index is not None) == (name == "scan")
        q = {k: v.clone() for k, v in start.items()}
        _run_stage(ctx, m, cfg, "body", st, q, None, False, [])
        moved[name] = float((q["transl"] - start["transl"]).norm())
        if name == "scan":   # the scan pulls the root back toward the body it was rendered from
            assert float((q["transl"] - truth["transl"]).norm()) < 0.08
    assert moved["scan"] > 0.01, moved
    assert moved["no scan"] == 0.0, moved
    # the same stage told to optimise the translation anyway moves it on the 2D keypoints alone
    st_all = replace(st, optimise=st.optimise + ["transl"])
    ctx = make_context(no_scan, prep, m, cfg, [], np.random.default_rng(0))
    q = {k: v.clone() for k, v in start.items()}
    _run_stage(ctx, m, cfg, "body", st_all, q, None, False, [])
    assert float((q["transl"] - start["transl"]).norm()) > 1e-3
