"""Mirrored keypoint labels (``core/fit/keypoint_labels.py``): the table, the warm frame's choice,
and a back view whose detector exchanged left and right, fitted with and without the mirrored
starts (known answer: the true heading); one limb pair swapped alone, in a warm frame and in the
cold frame before it, and a cold frame fitted to it crossed (known answer: the true body)."""
import numpy as np
import pytest
import torch

from core.body.base import BODY25_MIRROR, BODY25_NAMES
from core.fit.keypoint_labels import (
    LIMBS,
    crossed_limbs,
    keypoint_error_px,
    limbs_to_swap,
    mirror_keypoints,
    previous_body_prefers_mirrored,
    swap_limbs,
)


def test_the_mirror_table_exchanges_left_and_right_and_keeps_the_midline():
    for i, name in enumerate(BODY25_NAMES):
        other = BODY25_NAMES[BODY25_MIRROR[i]]
        if name.startswith("left_"):
            assert other == "right_" + name[5:]
        elif name.startswith("right_"):
            assert other == "left_" + name[6:]
        else:
            assert other == name
    kp = torch.rand(25, 3)
    assert torch.equal(mirror_keypoints(mirror_keypoints(kp)), kp)


def _front_view_px() -> torch.Tensor:
    """(25, 2) pixels of a schematic body facing the camera: its left side on the image's right."""
    parts = sorted({n.removeprefix("left_").removeprefix("right_") for n in BODY25_NAMES})
    px = torch.zeros(25, 2)
    for i, name in enumerate(BODY25_NAMES):
        side = 60.0 if name.startswith("left_") else -60.0 if name.startswith("right_") else 0.0
        part = name.removeprefix("left_").removeprefix("right_")
        px[i] = torch.tensor([500.0 + side, 100.0 + 30.0 * parts.index(part)])  # a pair at one height
    return px


def test_a_warm_frame_mirrors_the_labels_only_when_the_previous_body_says_so():
    prev = _front_view_px()
    conf = torch.full((25, 1), 0.9)
    as_seen = torch.cat([prev + 3.0, conf], 1)
    assert not previous_body_prefers_mirrored(prev, as_seen, 0.6)
    assert previous_body_prefers_mirrored(prev, mirror_keypoints(as_seen), 0.6)
    # a side view: left and right overlap in 2D, so neither labelling is clearly better
    side = prev.clone()
    side[:, 0] = 500.0
    assert not previous_body_prefers_mirrored(side, mirror_keypoints(torch.cat([side + 3.0, conf], 1)), 0.6)
    # too few confident keypoints: no evidence, no change
    few = as_seen.clone()
    few[2:, 2] = 0.0
    assert keypoint_error_px(prev, few) == float("inf")
    assert not previous_body_prefers_mirrored(prev, mirror_keypoints(few), 0.6)


def test_a_limb_swap_exchanges_that_pair_alone_and_twice_is_none():
    kp = torch.rand(25, 3)
    for limb, parts in LIMBS.items():
        out = swap_limbs(kp, [limb])
        moved = {BODY25_NAMES[i] for i in torch.nonzero((out != kp).any(1)).reshape(-1).tolist()}
        assert moved == {f"{side}_{p}" for p in parts for side in ("left", "right")}
        assert torch.equal(swap_limbs(out, [limb]), kp)
    # both limb pairs exchanged, then the whole body mirrored: only the torso's pairs stay exchanged
    torso = mirror_keypoints(swap_limbs(kp, list(LIMBS)))
    moved = {BODY25_NAMES[i].split("_", 1)[1] for i in torch.nonzero((torso != kp).any(1)).reshape(-1).tolist()}
    assert moved == {"shoulder", "hip", "eye", "ear"}


def test_a_body_is_crossed_only_when_both_far_ends_of_a_pair_cross_its_midline(anny_model):
    """The mean body at rest crosses nothing; with the left and right knees and ankles exchanged
    (a fit to a detector's leg swap) its legs cross, and so do its arms with the elbows and wrists
    exchanged; with the ankles alone exchanged (crossed ankles) or the wrists alone (folded arms)
    nothing does. Turning or moving the body changes none of it."""
    from scipy.spatial.transform import Rotation

    with torch.no_grad():
        rest = anny_model(**anny_model.zero_params(1)).body25[0].numpy().astype(np.float64)

    def exchanged(b, parts):
        b = b.copy()
        for p in parts:
            left, right = BODY25_NAMES.index(f"left_{p}"), BODY25_NAMES.index(f"right_{p}")
            b[[left, right]] = b[[right, left]]
        return b

    turn = Rotation.from_rotvec([0.3, -2.0, 0.5]).as_matrix()
    for pose in (lambda b: b, lambda b: b @ turn.T + np.array([1.0, -2.0, 0.5])):
        assert crossed_limbs(pose(rest), 0.5) == ()
        assert crossed_limbs(pose(exchanged(rest, ["knee", "ankle"])), 0.5) == ("legs",)
        assert crossed_limbs(pose(exchanged(rest, ["elbow", "wrist", "knee", "ankle"])), 0.5) == ("arms", "legs")
        assert crossed_limbs(pose(exchanged(rest, ["ankle", "wrist"])), 0.5) == ()
    # the ratio is a fraction of the root width: the legs cross just above the wider of the
    # rest body's knee and ankle spacings, in hip widths, and not just below it
    def at(name):
        return rest[BODY25_NAMES.index(name)]
    spread = max(np.linalg.norm(at(f"left_{p}") - at(f"right_{p}")) for p in ("knee", "ankle"))
    widths = spread / np.linalg.norm(at("left_hip") - at("right_hip"))
    assert "legs" not in crossed_limbs(rest, 0.99 * widths)
    assert "legs" in crossed_limbs(rest, 1.01 * widths)


def test_a_warm_frame_doubts_a_limb_pair_only_when_the_previous_body_says_so():
    prev = _front_view_px()
    conf = torch.full((25, 1), 0.9)
    as_seen = torch.cat([prev + 3.0, conf], 1)
    assert limbs_to_swap(prev, as_seen, 0.6) == ()
    assert limbs_to_swap(prev, swap_limbs(as_seen, ["legs"]), 0.6) == ("legs",)
    assert limbs_to_swap(prev, swap_limbs(as_seen, ["arms", "legs"]), 0.6) == ("arms", "legs")
    # the whole body mirrored: both limb pairs read exchanged (the whole-body test comes first)
    assert limbs_to_swap(prev, mirror_keypoints(as_seen), 0.6) == ("arms", "legs")
    # a side view: the legs overlap in 2D, so neither labelling is clearly better
    side = prev.clone()
    side[:, 0] = 500.0
    assert limbs_to_swap(side, swap_limbs(torch.cat([side + 3.0, conf], 1), ["legs"]), 0.6) == ()
    # one confident keypoint of the pair: no evidence, no doubt
    weak = swap_limbs(as_seen, ["arms"])
    for name in ("left_elbow", "right_elbow", "left_wrist"):
        weak[BODY25_NAMES.index(name), 2] = 0.0
    assert limbs_to_swap(prev, weak, 0.6) == ()


def test_the_best_mirrored_start_is_fitted_in_full_beside_the_detected_ones():
    from core.fit.fitting import _kept_starts

    def start(loss, mirrored):
        return (loss, f"{loss}", {}, mirrored, None, None, [])

    raced = [start(1.0, True), start(2.0, True), start(3.0, False), start(4.0, False), start(5.0, False)]
    assert [r[0] for r in _kept_starts(raced, 2)] == [3.0, 4.0, 1.0]
    detected = [start(1.0, False), start(2.0, False), start(3.0, False)]
    assert [r[0] for r in _kept_starts(detected, 2)] == [1.0, 2.0]          # no mirrored start: as before
    assert [r[0] for r in _kept_starts([start(1.0, True), start(2.0, True)], 2)] == [1.0, 2.0]


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """(camera, scene, prepared scene) of the tiny room without a table."""
    from core.fit.scene_prep import prepare_scene
    from core.synth import tiny_scenes as S

    cam, scene = S.default_camera(), S.simple_scene(table=False)
    prep = prepare_scene(scene, camera=cam, sdf_dim=40, cache_dir=tmp_path_factory.mktemp("sdf"), use_cache=False)
    return cam, scene, prep


def _render(model, room, joints, orient=None):
    """(Frame, ground truth) of a standing body with the ``joints`` {name: axis-angle} bent."""
    from core.synth import tiny_scenes as S

    cam, scene, _ = room
    bp = torch.zeros(1, 3 * model.num_body_joints)
    names = model.body_joint_names
    for j, v in joints.items():
        bp[0, 3 * names.index(j):3 * names.index(j) + 3] = torch.tensor(v)
    kw = {} if orient is None else {"orient": orient}
    params = S.standing_params(model, body_pose=bp, **kw)
    frame, gt = S.render_frame(model, params, scene, cam, stride=6)
    return frame, {**gt, "params": params}


def test_a_warm_frame_takes_the_ambiguous_person_its_previous_body_agrees_with(anny_model, room):
    """An empty mask cannot tell a hidden person from a confident one off the body (a poster):
    the reader keeps the confident pick and the other pose; warm-started from a body where the
    person is, the fit takes that person's keypoints (and drops the hands of the first pick)."""
    import dataclasses

    from core.fit.fitting import _person_of_previous_fit

    m, prep = anny_model, room[2]
    frame, gt = _render(m, room, {})
    person = np.asarray(frame.keypoints, np.float32).copy()
    person[:, 2] = np.where(person[:, 2] > 0, 0.3, 0.0)
    poster = person.copy()
    poster[:, 0] += 500.0
    poster[:, 2] = np.where(person[:, 2] > 0, 0.9, 0.0)
    hand = np.ones((21, 3), np.float32)
    ambiguous = dataclasses.replace(frame, keypoints=poster, other_poses=[person], hand_left=hand,
                                    flags=["multiple_people", "ambiguous_person"])
    previous = {k: v.numpy() for k, v in gt["params"].items()}
    chosen, switched = _person_of_previous_fit(ambiguous, prep, m, previous)
    assert switched
    np.testing.assert_array_equal(chosen.keypoints, person)
    np.testing.assert_array_equal(chosen.other_poses[0], poster)
    assert chosen.hand_left is None
    # the pick already the person the previous body agrees with: it stays; a cold frame: it stays
    at_poster = dataclasses.replace(ambiguous, keypoints=person, other_poses=[poster])
    assert not _person_of_previous_fit(at_poster, prep, m, previous)[1]
    assert not _person_of_previous_fit(ambiguous, prep, m, None)[1]


@pytest.mark.slow
def test_a_back_view_with_mirrored_detections_is_fitted_facing_away(anny_model, room):
    import dataclasses

    from scipy.spatial.transform import Rotation

    from core.body.rotations import axis_angle_to_matrix
    from core.fit.config import load_config
    from core.fit.fitting import fit_frame
    from core.synth import tiny_scenes as S

    m, prep = anny_model, room[2]
    facing_away = (Rotation.from_rotvec([0.0, 0.0, np.pi]) * Rotation.from_rotvec(S.FACING_CAMERA)).as_rotvec()
    frame, gt = _render(m, room, {"left_shoulder": [0.0, 0.0, -0.6], "right_elbow": [0.0, -0.9, 0.0],
                                  "left_knee": [0.4, 0, 0]}, orient=tuple(facing_away))
    # the detector exchanged left and right, as detectors do on back views
    frame = dataclasses.replace(frame, keypoints=frame.keypoints[BODY25_MIRROR])
    true_fwd = axis_angle_to_matrix(gt["params"]["global_orient"])[0, :, 2]
    fast = ["optim.max_iter=8", "optim.max_outer=2", "init.max_iter=15", "init.yaw_sweep_deg=90.0"]

    def forward(res):
        return axis_angle_to_matrix(torch.as_tensor(res.params["global_orient"]))[0, :, 2]

    res = fit_frame(frame, prep, m, load_config("ours", fast))
    assert res.status == "ok"
    assert "keypoints_mirrored" in res.flags and "mirrored labels" in res.diagnostics["hypotheses"]["chosen"]
    assert float(forward(res) @ true_fwd) > 0.7   # faces away from the camera, as the truth does
    # without the mirrored starts the fit believes the labels and turns the body to the camera
    trusting = fit_frame(frame, prep, m, load_config("ours", fast + ["init.mirror_labels=false"]))
    assert "keypoints_mirrored" not in trusting.flags
    assert float(forward(trusting) @ true_fwd) < 0.0


@pytest.mark.slow
def test_a_warm_frame_takes_the_labels_of_the_previous_fit(anny_model, room):
    """A front view fitted cold, then the next frame with the detector's left and right
    exchanged, warm-started from it: the frame is fitted to the keypoints mirrored back, and
    lands where the first one did; with ``warm_start.mirror_ratio = 0`` (and the limb-by-limb
    check off, ``warm_start.limb_ratio = 0``) it believes them."""
    import dataclasses

    from core.fit.config import load_config
    from core.fit.fitting import fit_frame
    from core.metrics import v2v

    m, prep = anny_model, room[2]
    frame, gt = _render(m, room, {"left_shoulder": [0.0, 0.0, -0.6], "right_elbow": [0.0, -0.9, 0.0]})
    fast = ["optim.max_iter=8", "optim.max_outer=2", "init.max_iter=15", "init.yaw_sweep_deg=90.0",
            "init.always_flip=false", "init.mirror_labels=false", 'warm_start.stages=["contact"]']
    cfg = load_config("ours", fast)
    first = fit_frame(frame, prep, m, cfg)
    assert "keypoints_mirrored" not in first.flags
    mirrored = dataclasses.replace(frame, index=frame.index + 1, keypoints=frame.keypoints[BODY25_MIRROR])
    nxt = fit_frame(mirrored, prep, m, cfg, init=first.torch_params())
    assert nxt.timings.get("warm_start") and "keypoints_mirrored" in nxt.flags
    assert v2v(nxt.vertices, gt["vertices_world"]) < v2v(first.vertices, gt["vertices_world"]) + 10.0
    # the limb-by-limb check alone would exchange the arms and the legs back: both off
    believing = fit_frame(mirrored, prep, m,
                          load_config("ours", fast + ["warm_start.mirror_ratio=0", "warm_start.limb_ratio=0"]),
                          init=first.torch_params())
    assert "keypoints_mirrored" not in believing.flags
    assert v2v(believing.vertices, gt["vertices_world"]) > v2v(nxt.vertices, gt["vertices_world"]) + 20.0


@pytest.mark.slow
def test_a_warm_frame_with_the_legs_swapped_alone_is_fitted_to_them_exchanged_back(anny_model, room):
    """A front view with the left knee raised, fitted cold; the next frame's detector exchanged
    the legs alone. Warm-started, the previous body doubts the legs, both labellings run, and the
    frame is fitted to the legs exchanged back (flag ``limbs_swapped``), landing near the first
    fit; with ``warm_start.limb_ratio = 0`` it believes them and ends further off. The frame after
    it, labelled right again, keeps its labels."""
    import dataclasses

    from core.fit.config import load_config
    from core.fit.fitting import fit_frame
    from core.metrics import v2v

    m, prep = anny_model, room[2]
    frame, gt = _render(m, room, {"left_hip": [-1.2, 0.0, 0.0], "left_knee": [1.2, 0.0, 0.0]})
    fast = ["optim.max_iter=8", "optim.max_outer=2", "init.max_iter=15", "init.yaw_sweep_deg=90.0",
            "init.always_flip=false", "init.mirror_labels=false", 'warm_start.stages=["contact"]']
    cfg = load_config("ours", fast)
    first = fit_frame(frame, prep, m, cfg)
    assert "limbs_swapped" not in first.flags
    swapped = dataclasses.replace(frame, index=frame.index + 1, keypoints=swap_limbs(torch.as_tensor(frame.keypoints), ["legs"]).numpy())
    nxt = fit_frame(swapped, prep, m, cfg, init=first.torch_params())
    assert nxt.timings.get("warm_start") and "limbs_swapped" in nxt.flags
    assert nxt.diagnostics["limb_labels"]["exchanged"] == ["legs"]
    err = {"first": v2v(first.vertices, gt["vertices_world"]), "next": v2v(nxt.vertices, gt["vertices_world"])}
    believing = fit_frame(swapped, prep, m, load_config("ours", fast + ["warm_start.limb_ratio=0"]),
                          init=first.torch_params())
    err["believing"] = v2v(believing.vertices, gt["vertices_world"])
    print("V2V mm:", {k: round(v, 1) for k, v in err.items()})
    assert "limbs_swapped" not in believing.flags and "limb_labels" not in believing.diagnostics
    assert err["next"] < err["first"] + 10.0
    assert err["believing"] > err["next"] + 20.0
    right_again = dataclasses.replace(frame, index=frame.index + 2)
    after = fit_frame(right_again, prep, m, cfg, init=nxt.torch_params())
    assert "limbs_swapped" not in after.flags
    assert v2v(after.vertices, gt["vertices_world"]) < err["first"] + 10.0


def test_a_turned_view_with_mirrored_detections_gets_a_kabsch_start_from_the_mirrored_labels(anny_model, room):
    """A person turned 45 degrees from the camera whose detector exchanged left and right: the
    rigid fit of the torso lifted onto the depth, with the labels mirrored back, starts facing
    the way the person does (known answer: the true forward direction); the Kabsch start from
    the labels as detected faces the other way. Without ``init.mirror_kabsch`` that start is not
    among the candidates."""
    import dataclasses

    from scipy.spatial.transform import Rotation

    from core.body.rotations import axis_angle_to_matrix
    from core.fit import init as fit_init
    from core.fit.config import load_config
    from core.fit.energy import make_context
    from core.synth import tiny_scenes as S

    m, prep = anny_model, room[2]
    turned = (Rotation.from_rotvec([0.0, 0.0, np.pi / 4]) * Rotation.from_rotvec(S.FACING_CAMERA)).as_rotvec()
    frame, gt = _render(m, room, {"left_shoulder": [0.0, 0.0, -0.6]}, orient=tuple(turned))
    frame = dataclasses.replace(frame, keypoints=frame.keypoints[BODY25_MIRROR])
    true_fwd = axis_angle_to_matrix(gt["params"]["global_orient"])[0, :, 2].numpy()

    def candidates(overrides):
        cfg = load_config("ours", ["init.max_iter=15", "init.yaw_sweep_deg=90.0", *overrides])
        ctx = make_context(frame, prep, m, cfg, [], np.random.default_rng(0))
        _, info = fit_init.initialise(ctx, frame, m.zero_params(1))
        return {label: axis_angle_to_matrix(q["global_orient"])[0, :, 2].numpy() @ true_fwd
                for label, q, _ in info["candidates"]}

    facing = candidates([])
    assert facing["kabsch, mirrored labels, straight legs"] > 0.9, facing
    assert facing["kabsch, straight legs"] < 0.0, facing
    assert not any(label.startswith("kabsch, mirrored") for label in candidates(["init.mirror_kabsch=false"]))


@pytest.mark.slow
def test_a_cold_frame_with_the_arms_swapped_alone_is_not_fitted_mirrored(anny_model, room):
    """A person turned 60 degrees from the camera, the left arm raised forward, the detector
    swapping the arms alone. Cold, the mirrored labels beat the labels as detected (each is one
    part wrong) and the body comes out mirrored; the arms exchanged on the best detected body
    (``init.limb_labels``) beat both, the frame is flagged ``limbs_swapped``, not mirrored, and
    lands far nearer the truth."""
    import dataclasses

    from scipy.spatial.transform import Rotation

    from core.fit.config import load_config
    from core.fit.fitting import fit_frame
    from core.metrics import v2v
    from core.synth import tiny_scenes as S

    m, prep = anny_model, room[2]
    turned = (Rotation.from_rotvec([0.0, 0.0, np.deg2rad(60.0)]) * Rotation.from_rotvec(S.FACING_CAMERA)).as_rotvec()
    frame, gt = _render(m, room, {"left_shoulder": [0.0, -1.2, 0.0], "right_elbow": [0.0, -0.9, 0.0]},
                        orient=tuple(turned))
    frame = dataclasses.replace(frame, keypoints=swap_limbs(torch.as_tensor(frame.keypoints), ["arms"]).numpy())
    res = fit_frame(frame, prep, m, load_config("ours"))
    tried = res.diagnostics["hypotheses"]["limb_labels"][0]
    assert tried["why"] == "mirrored won"
    assert tried["chosen"] == "arms exchanged" and set(tried["tried"]) == {"arms", "legs"}
    assert "limbs_swapped" in res.flags and "keypoints_mirrored" not in res.flags
    mirrored = fit_frame(frame, prep, m, load_config("ours", ["init.limb_labels=false"]))
    assert "keypoints_mirrored" in mirrored.flags and "limb_labels" not in mirrored.diagnostics["hypotheses"]
    err = {"exchanged": v2v(res.vertices, gt["vertices_world"]), "mirrored": v2v(mirrored.vertices, gt["vertices_world"])}
    print("V2V mm:", {k: round(v, 1) for k, v in err.items()})
    assert err["exchanged"] < 40.0
    assert err["mirrored"] > err["exchanged"] + 50.0


def _legs_crossed(result) -> bool:
    return "legs" in crossed_limbs(result.body25, 0.5)


@pytest.mark.slow
def test_a_cold_frame_fitted_with_its_legs_crossed_gets_them_exchanged(anny_model, room):
    """A front view with the left knee raised whose detector swapped the legs alone. Fitted to
    the labels as detected, the body holds its legs crossed over its midline; the crossed pair is
    refitted exchanged (``init.crossed_limb_ratio``), which wins: the frame is flagged
    ``limbs_swapped``, its legs no longer cross, and it lands far nearer the truth than the fit
    with the test off."""
    import dataclasses

    from core.fit.config import load_config
    from core.fit.fitting import fit_frame
    from core.metrics import v2v

    m, prep = anny_model, room[2]
    frame, gt = _render(m, room, {"left_hip": [-1.2, 0.0, 0.0], "left_knee": [1.2, 0.0, 0.0]})
    frame = dataclasses.replace(frame, keypoints=swap_limbs(torch.as_tensor(frame.keypoints), ["legs"]).numpy())
    fast = ["init.max_iter=15", "init.yaw_sweep_deg=90.0", "init.always_flip=false", "init.mirror_labels=false"]
    res = fit_frame(frame, prep, m, load_config("ours", fast))
    believing = fit_frame(frame, prep, m, load_config("ours", fast + ["init.crossed_limb_ratio=0"]))
    err = {"exchanged": v2v(res.vertices, gt["vertices_world"]), "believing": v2v(believing.vertices, gt["vertices_world"])}
    print("V2V mm:", {k: round(v, 1) for k, v in err.items()})
    tried = res.diagnostics["hypotheses"]["limb_labels"][-1]
    assert tried["why"] == "crossed" and tried["chosen"] == "legs exchanged"
    assert "limbs_swapped" in res.flags and not _legs_crossed(res)
    assert _legs_crossed(believing) and "limbs_swapped" not in believing.flags
    assert err["believing"] > err["exchanged"] + 30.0


@pytest.mark.slow
def test_a_warm_frame_after_a_crossed_fit_uncrosses_its_legs(anny_model, room):
    """The frame after a cold frame fitted to a leg swap with its legs crossed (the test above
    off), labelled right again. The previous body doubts the legs; as labelled, the warm schedule
    alone would keep them crossed and lose to the labels exchanged, handing the swap on. Racing
    the legs at rest as well (``warm_start.limb_from_rest``), the labels as they are win and the
    legs uncross; without it the frame is flagged ``limbs_swapped`` and stays crossed."""
    import dataclasses

    from core.fit.config import load_config
    from core.fit.fitting import fit_frame
    from core.metrics import v2v

    m, prep = anny_model, room[2]
    frame, gt = _render(m, room, {"left_hip": [-1.2, 0.0, 0.0], "left_knee": [1.2, 0.0, 0.0]})
    swapped = dataclasses.replace(frame, keypoints=swap_limbs(torch.as_tensor(frame.keypoints), ["legs"]).numpy())
    fast = ["init.max_iter=15", "init.yaw_sweep_deg=90.0", "init.always_flip=false", "init.mirror_labels=false",
            "init.crossed_limb_ratio=0", "recovery.use=false"]
    first = fit_frame(swapped, prep, m, load_config("ours", fast))
    assert _legs_crossed(first)
    right_again = dataclasses.replace(frame, index=frame.index + 1)
    nxt = fit_frame(right_again, prep, m, load_config("ours", fast), init=first.torch_params())
    stuck = fit_frame(right_again, prep, m, load_config("ours", fast + ["warm_start.limb_from_rest=false"]),
                      init=first.torch_params())
    err = {"next": v2v(nxt.vertices, gt["vertices_world"]), "stuck": v2v(stuck.vertices, gt["vertices_world"])}
    print("V2V mm:", {k: round(v, 1) for k, v in err.items()}, nxt.diagnostics["limb_labels"])
    assert nxt.diagnostics["limb_labels"]["chosen"] == "as labelled"
    assert "limbs_swapped" not in nxt.flags and not _legs_crossed(nxt)
    assert "limbs_swapped" in stuck.flags and _legs_crossed(stuck)
    assert err["stuck"] > err["next"] + 30.0
