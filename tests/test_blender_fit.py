"""Fitting in Blender: fit body / sequence, compare methods, regions, figure, export, batch_fit.py.

One child process (``blender_harness._child_fit``: the bpy module, the extension registered from
its source folder) runs every operator headless on a tiny synthetic recording
(``core.synth``, one chair scene, two frames) with a fast fit config, and reports; the tests
here assert on the report. ``batch_fit.py`` runs end to end in its own processes.
"""
from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
import blender_harness as H  # noqa: E402

pytestmark = [pytest.mark.blender]
HAS_BPY = importlib.util.find_spec("bpy") is not None
needs_bpy = pytest.mark.skipif(not HAS_BPY, reason="needs the bpy module")

DATA_KINDS = ("objects", "meshes", "armatures", "actions", "materials", "collections", "node_groups",
              "cameras", "lights", "worlds")


@pytest.fixture(scope="module")
def fixture(tmp_path_factory, anny_model):
    if not HAS_BPY:
        pytest.skip("needs the bpy module")
    fx = H.build_fit_fixture(tmp_path_factory.mktemp("fitdata") / "data", model=anny_model)
    assert len(fx["frames"]) == 2, f"the synthetic recording should keep two frames (seed {H.FIT_SEED}): {fx}"
    return fx


@pytest.fixture(scope="module")
def run(fixture, tmp_path_factory):
    return H.checked(H.run_fit_harness(tmp_path_factory.mktemp("blender_fit"), fixture, timeout=400))


@pytest.fixture(scope="module")
def facts(run):
    return H.facts_of(run)


def _added(step: dict) -> dict:
    return {k: step["after"][k] - step["before"][k] for k in DATA_KINDS}


def test_operators_and_panels_registered(facts):
    reg = facts["registration"]
    assert all(reg["operators"].values()), reg["operators"]
    assert all(reg["panels"].values()), reg["panels"]
    assert reg["scene_props"] == sorted(["results_root", "overrides", "compare_offset", "show_free_zone",
                                         "show_shadow_volume", "figure_path", "export_dir"])
    assert reg["background"] is True  # the module: every operator takes the synchronous path


# -- bad input -----------------------------------------------------------------------------------
FAILURES = {  # case -> a piece of the error message
    "empty_root": "set the data root",
    "wrong_folder": "no_such_folder: dataset folder not found",
    "wrong_folder_regions": "no_such_folder: dataset folder not found",
    "missing_recording": "NoSuch_00001_01: recording not found",
    "no_scene": "scenes/Nowhere.ply: file not found",
    "no_person": "no person in frame",
    "no_person_sequence": "no person in frame",
    "no_person_regions": "no person in frame",
    "frame_outside": "the current frame (99) is outside recording",
    "bad_frames": "7:9",
    "bad_override": "config key 'optim.bogus.x'",
    "unknown_method_key": "config key 'nosuchtable'",
    "figure_without_bodies": "no fitted body",
    "inject_properties": "injected failure",
    "inject_keyframes": "injected failure",
    "inject_commit": "injected failure at commit",
}


@pytest.mark.parametrize("case", sorted(FAILURES))
def test_bad_input_reports_an_error_and_leaves_nothing(facts, case):
    f = facts["failures"][case]
    assert f["result"] is None
    assert f["error"] and f["error"].startswith("Error: ") and FAILURES[case] in f["error"], f["error"]
    # no new objects, meshes, armatures, actions, materials, collections ...; scene frame range,
    # current frame, camera and render settings unchanged; no job left running
    assert f["left_behind"] == {}
    assert f["busy_after"] is False


def test_no_person_names_the_files(facts):
    msg = facts["failures"]["no_person"]["error"]
    assert f"keypoints/{H.FIT_EMPTY_REC}/" in msg and f"recordings/{H.FIT_EMPTY_REC}/BodyIndexColor/" in msg


def test_export_needs_a_selected_body(facts):
    f = facts["failures"]["export_without_body"]
    assert f["result"] is None and "poll() failed" in f["error"] and f["left_behind"] == {}


def test_build_failure_keeps_the_scene_settings(facts):
    assert facts["build_failures"]["frame_range_kept"] == [5, 60]


# -- fit sequence ----------------------------------------------------------------------------------
def test_fit_sequence_builds_an_animated_rigged_body(facts, fixture):
    s = facts["fit_sequence"]
    assert s["call"] == {"result": ["FINISHED"], "error": None}
    b = s["body"]
    rec = fixture["recording"]
    assert b["name"] == f"fz-tsv {rec}" and b["rig"] == f"fz-tsv {rec} rig" and b["rig_type"] == "ARMATURE"
    assert b["collections"] == [f"FZ fz-tsv {rec}"] and b["rig_collections"] == [f"FZ fz-tsv {rec}"]
    assert b["parent_is_rig"] and b["modifiers"] == [["ARMATURE", b["rig"]]]
    assert b["bones"] == b["rig_bones"] == b["vertex_groups"] > 20
    assert b["vertices"] == b["rig_vertices"]
    assert b["materials"] == ["FZ fz-tsv"]
    assert _added(s) == {"objects": 2, "meshes": 1, "armatures": 1, "actions": 1, "materials": 1,
                         "collections": 1, "node_groups": 0, "cameras": 0, "lights": 0, "worlds": 0}


def test_keyframes_written_per_bone_for_every_fitted_frame(facts):
    b = facts["fit_sequence"]["body"]
    assert b["key_counts"] == [2] and b["key_frames"] == [1.0, 2.0]  # one key per fitted frame, frame = index + 1
    assert b["quaternion_fcurves"] == 4 * b["bones"]
    assert b["location_fcurves"] >= 3  # the root's location (and any bone that moves)
    assert b["fcurves"] == b["quaternion_fcurves"] + b["location_fcurves"]
    assert b["interpolations"] == ["LINEAR"] and b["rotation_modes"] == ["QUATERNION"]


def test_armature_reproduces_the_rig(facts):
    b = facts["fit_sequence"]["body"]
    assert b["bone_error"] < 1e-4  # every bone's head in the world = the rig's joint at frame t
    assert b["skin_error"] < 1e-3  # Blender's armature-deformed mesh = rig.skin(t), metres


def test_scene_frame_range_and_fps(facts):
    s = facts["fit_sequence"]
    assert s["before"]["frame_range"] == [10, 250] and s["after"]["frame_range"] == [1, 2]
    assert s["after"]["fps"] == 30


def test_metrics_stored_on_the_body(facts):
    b = facts["fit_sequence"]["body"]
    for k in ("nc", "vnc", "pm", "time_s"):
        assert len(b["metrics"][k]) == 2, k
        assert np.isfinite(b["metrics_mean"][k]), k
        assert b["metrics_mean"][k] == pytest.approx(np.mean(b["metrics"][k]))
    assert 0.0 <= b["metrics_mean"]["nc"] <= 1.0 and b["metrics_mean"]["time_s"] > 0
    assert b["param_dims"]["transl"] == 3 and b["param_dims"]["global_orient"] == 3


def test_panel_follows_the_active_body(facts):
    s = facts["fit_sequence"]
    assert s["panel_polls"] == {"body": True, "rig": True, "room": False}
    labels = s["panel_labels"]
    for needed in ("NC ↑", "VNC ↑", "PM ↓", "Time ↓", "mean", "this frame"):
        assert needed in labels
    assert any(lbl.endswith(" mm") for lbl in labels) and any(lbl.endswith(" s") for lbl in labels)
    assert all(s["panel_operators"].values()) and s["panel_bad_props"] == []
    assert {"fz.fit_body", "fz.fit_sequence", "fz.compare_methods", "fz.compute_regions", "fz.render_figure",
            "fz.export_result"} <= set(s["panel_operators"])


def test_panel_warns_of_a_body_off_the_human_range_or_off_its_support(facts):
    shown = facts["fit_sequence"]["panel_flag_labels"]
    assert "body outside the human range: check this frame" in shown["implausible"]
    assert "body floats above or has sunk into the scene: check this frame" in shown["unsupported"]
    assert "flags: no_depth" in shown["no_depth"]
    assert not any("check this frame" in t for t in shown["no_depth"])   # information, not a warning


# -- fit body ------------------------------------------------------------------------------------------
def test_fit_body_fits_the_current_frame(facts, fixture):
    f = facts["fit_body"]
    assert f["call"] == {"result": ["FINISHED"], "error": None}
    b = f["body"]
    assert b["frames"] == [fixture["frames"][1]] and b["frame_numbers"] == [2]  # the time cursor was on frame 2
    assert b["key_counts"] == [1] and b["skin_error"] < 1e-3
    assert f["after"]["frame_range"] == f["before"]["frame_range"]  # a single frame leaves the range alone


def test_fit_body_results_match_what_blender_shows(facts):
    f = facts["fit_body"]
    assert f["ply_written"] and f["run_json"]  # the results root gets PROX's layout
    assert f["ply_error"] < 1e-3  # the deformed mesh = the engine's world-frame mesh of the fit


def test_worker_thread_progress_and_cancel(facts):
    t = facts["threaded"]
    full, cancel = t["full"], t["cancel"]
    assert full["ret"] == ["FINISHED"] and full["fitted"] == 1, t
    assert full["busy_while_running"] and not full["busy_after"], t
    assert full["other_events"] == ["PASS_THROUGH"], t  # the interface keeps its events
    assert full["progress_states"] >= 2, t
    assert cancel["esc"] == ["RUNNING_MODAL"] and cancel["cancelled"] is True and cancel["fitted"] == 0, t
    assert not cancel["busy_after"], t


# -- regions ----------------------------------------------------------------------------------------------
def test_compute_regions_builds_two_point_objects(facts, fixture):
    r = facts["regions"]
    rec = fixture["recording"]
    assert r["call"] == {"result": ["FINISHED"], "error": None}
    assert r["names"] == sorted([f"{rec} f1 free zone", f"{rec} f1 TSV"])  # f1: Blender frame 1, the first frame
    assert r["points"]["free_zone"] > 50 and r["points"]["shadow_volume"] > 50
    assert r["points"] == r["engine_points"]  # the engine's points counted on the objects ...
    for k in ("free_zone", "shadow_volume"):  # ... and a sparse display of them, one vertex each
        assert r["shown"][k] == min(r["points"][k], r["points_limit"])
    assert sorted(r["evaluated_points"]) == sorted(r["shown"].values())  # shown and rendered as points
    assert r["materials"] == ["FZ free zone", "FZ shadow volume"] and r["colors"][0] != r["colors"][1]
    assert r["collection"] == [f"FZ regions {rec}"]
    assert r["centre_source"] == f"fit fz-tsv {rec}"  # around the selected fit
    assert _added({"before": r["before"], "after": r["mid"]})["objects"] == 2


def test_region_visibility_toggles(facts):
    r = facts["regions"]
    assert r["hidden_fz_off"] == {"fz": [True, True], "sv": [False, False]}
    assert r["hidden_sv_off"] == {"fz": [False, False], "sv": [True, True]}


def test_regions_again_replace_and_follow_the_scan(facts):
    r = facts["regions"]
    assert r["call2"] == {"result": ["FINISHED"], "error": None}
    assert r["after_second"] == 2 and r["names2"] == r["names"]  # replaced, same names
    assert r["centre_source2"] == ["scan", "scan"]  # nothing selected: around the scan centroid


# -- compare ---------------------------------------------------------------------------------------------------
def test_compare_methods_overlays_three_bodies(facts, fixture):
    c = facts["compare"]
    assert c["call"] == {"result": ["FINISHED"], "error": None}
    assert c["collection"] == f"FZ compare {fixture['recording']} frame 1"
    assert sorted(c["bodies"]) == ["fz-tsv", "prox-d", "smplify-d"]
    colors = [tuple(np.round(b["material_color"], 3)) for b in c["bodies"].values()]
    assert len(set(colors)) == 3
    for m, b in c["bodies"].items():
        assert b["materials"] == [f"FZ {m}"] and b["key_counts"] == [1] and b["frame_numbers"] == [1]
        assert b["skin_error"] < 1e-3 and b["rig_location"] == [0.0, 0.0, 0.0]
    assert _added(c)["objects"] == 6 and _added(c)["armatures"] == 3


def test_compare_side_by_side(facts):
    s = facts["compare_side_by_side"]
    assert s["call"] == {"result": ["FINISHED"], "error": None}
    x = np.asarray(s["camera_x"])
    locs = s["rig_locations"]
    assert np.allclose(locs["fz-tsv"], 0.0)
    assert np.allclose(locs["prox-d"], 1.0 * x, atol=1e-6) and np.allclose(locs["smplify-d"], 2.0 * x, atol=1e-6)
    assert s["prox_d"]["skin_error"] < 1e-3  # still the rig, moved along
    assert s["new_collections"] == 0 and s["bodies_in_collection"] == 3  # the same frame again: replaced in place


# -- figure ------------------------------------------------------------------------------------------------------
def test_render_figure_png(facts):
    g = facts["figure"]
    assert g["call"] == {"result": ["FINISHED"], "error": None}
    assert g["png"] is not None and g["png"]["variance"] > 0
    cells = g["cells"]
    assert set(cells) == {"colour", "legend", *(f"{m} {v}" for m in ("fz-tsv", "prox-d", "smplify-d")
                                                 for v in ("camera", "side"))}
    for m in ("fz-tsv", "prox-d", "smplify-d"):
        cam, side = cells[f"{m} camera"], cells[f"{m} side"]
        assert cam["size"] == [160, 90] and side["size"] == [160, 90]
        assert cam["differs_from_colour"] > 0.002  # the body is drawn over the colour image
        assert side["variance"] > 10 and side["not_white"] > 0.5  # not blank, not the page background
        assert g["coverage"][f"{m} camera"] > 0.002 and g["coverage"][f"{m} side"] > 0.01
    assert g["warnings"] == []
    assert g["figure_image"]


def test_render_figure_restores_the_scene(facts):
    g = facts["figure"]
    assert {k: (g["before"][k], g["after"][k]) for k in g["before"] if g["before"][k] != g["after"][k]} == {}
    assert g["busy_after"] is False


# -- export -----------------------------------------------------------------------------------------------------------
def test_export_result_files(facts):
    e = facts["export"]
    assert e["call"] == {"result": ["FINISHED"], "error": None}
    assert e["files"] == {".fbx": True, ".abc": True, ".npz": True} and min(e["sizes"].values()) > 1000
    assert e["pkls"] == [True, True]
    assert e["npz_shapes"]["transl"] == [2, 3] and e["npz_shapes"]["frames"] == [2]
    assert {"metric_nc", "metric_vnc", "metric_pm", "metric_time_s", "rig_betas"} <= set(e["npz_keys"])
    assert e["npz_transl_error"] == 0.0 and e["pkl_transl_error"] < 1e-6
    assert {"transl", "global_orient", "betas", "body_pose", "body_model", "model_params"} <= set(e["pkl_keys"])
    assert e["selection_kept"] and e["range_kept"]


def test_fbx_and_alembic_round_trip(facts):
    rt = facts["export"]["roundtrip"]
    assert rt["fbx"]["objects"] == ["ARMATURE", "MESH"]
    assert max(rt["fbx"]["errors"]) < 1e-3  # FBX re-imported (Blender's defaults) shows the same mesh at every frame
    assert "MESH" in rt["abc"]["objects"] and max(rt["abc"]["errors"]) < 1e-3


def test_unregisters_cleanly(facts):
    assert facts["unregistered"] == {"classes_left": [], "scene_pointer_left": False, "handlers_left": [],
                                     "threads_left": []}


def test_blender_fit_tests_are_quick(run):
    # ~70 s on an idle 2-core machine; the bound only catches a regression (the CPU may be shared)
    assert run["seconds"] < 300, run["facts"]["timings"]


# -- batch_fit.py -----------------------------------------------------------------------------------------------------
def _batch_module():
    return H.load_module(ROOT / "batch_fit.py", "batch_fit")


def test_batch_shard_selection():
    b = _batch_module()
    names = [f"f{i}" for i in range(7)]
    assert b.shard_frames(names, b.parse_shard("0/3")) == ["f0", "f3", "f6"]
    assert b.shard_frames(names, b.parse_shard("2/3")) == ["f2", "f5"]
    assert b.shard_frames(names, None) == names
    for bad in ("3/3", "1", "a/b", "-1/2", "0/0"):
        with pytest.raises(Exception):
            b.parse_shard(bad)


def _fast_set():
    return [a for o in H.FAST_OVERRIDES for a in ("--set", o)]


@pytest.fixture(scope="module")
def batch_runs(fixture, tmp_path_factory):
    out = tmp_path_factory.mktemp("batch") / "fz-tsv"
    common = ["--data", fixture["root"], "--recording", fixture["recording"], "--method", "fz-tsv", "--out", str(out),
              *_fast_set()]
    shard = H.run_batch([*common, "--shard", "1/2", "--figure", "--samples", "2"], out.parent, timeout=300)
    shard["results_after"] = sorted(p.name for p in (out / fixture["recording"] / "results").glob("*")) \
        if (out / fixture["recording"] / "results").is_dir() else []
    again = H.run_batch(common, out.parent, timeout=120)  # frame 1 exists: neither --resume nor --overwrite
    resume = H.run_batch([*common, "--resume"], out.parent, timeout=300)
    return {"out": out, "shard": shard, "again": again, "resume": resume}


def test_batch_fit_shard_writes_results_blend_and_figure(batch_runs, fixture):
    r, out = batch_runs["shard"], batch_runs["out"]
    assert r["returncode"] == 0, r["stderr"]
    rec, (_, f1) = fixture["recording"], fixture["frames"]
    assert r["results_after"] == [f1]  # shard 1/2: the second frame only
    assert (out / "run.json").is_file() and json.loads((out / "run.json").read_text())["method"] == "fz-tsv"
    assert (out / "blender" / f"{rec}_shard1of2.blend").stat().st_size > 10_000
    fig = out / "blender" / f"{rec}_shard1of2_figure.png"
    assert fig.is_file()
    from PIL import Image

    assert np.asarray(Image.open(fig).convert("RGB")).astype(float).var() > 0
    assert "1 fitted, 0 skipped" in r["stderr"]


def test_batch_fit_refuses_existing_results(batch_runs):
    r = batch_runs["again"]
    assert r["returncode"] == 1
    assert "batch_fit.py: error:" in r["stderr"] and "--resume" in r["stderr"]


def test_batch_fit_resume_skips_finished_frames(batch_runs, fixture):
    r, out = batch_runs["resume"], batch_runs["out"]
    assert r["returncode"] == 0, r["stderr"]
    rec = fixture["recording"]
    assert all((out / rec / "results" / f / "000.pkl").is_file() for f in fixture["frames"])
    assert "1 fitted, 1 skipped" in r["stderr"]
    assert (out / "blender" / f"{rec}.blend").is_file()


def test_batch_fit_bad_recording_exits_non_zero(fixture, tmp_path):
    r = H.run_batch(["--data", fixture["root"], "--recording", "NoSuch_00001_01", "--method", "fz-tsv",
                     "--out", str(tmp_path / "fz-tsv")], tmp_path, timeout=120)
    assert r["returncode"] == 1
    assert "batch_fit.py: error:" in r["stderr"] and "NoSuch_00001_01: recording not found" in r["stderr"]
    assert not (tmp_path / "fz-tsv" / "blender").exists()


@needs_bpy
def test_batch_fit_bad_arguments(tmp_path):
    r = H.run_batch(["--data", "x"], tmp_path, timeout=60)
    assert r["returncode"] == 2 and "--recording" in r["stderr"]


# -- the Blender-free parts: figure tiling (core.figure), the job thread, config overrides ---------------
def test_figure_grid_tiles_and_labels():
    from core import figure as F

    red = np.zeros((20, 30, 3), np.uint8)
    red[..., 0] = 255
    rgba = np.zeros((20, 30, 4), np.float32)
    rgba[5:10, 5:10] = (0.0, 0.0, 1.0, 1.0)
    over = F.alpha_over(red, rgba)
    assert tuple(over[7, 7]) == (0, 0, 255) and tuple(over[0, 0]) == (255, 0, 0)
    grid, boxes = F.compose_grid([[red, over], [F.text_cell(["a", "b"], 30, 20), None]], col_labels=["x", "y"],
                                 row_labels=["r0", "r1"], return_boxes=True)
    assert boxes[1][1] is None
    x0, y0, x1, y1 = boxes[0][1]
    assert (x1 - x0, y1 - y0) == (30, 20) and np.array_equal(grid[y0:y1, x0:x1], over)
    assert boxes[0][0][0] > 0 and boxes[0][0][1] > 0  # room for the labels
    assert F.pixel_variance(grid) > 0
    assert F.resize(red, 15, 10).shape == (10, 15, 3)
    with pytest.raises(Exception):
        F.compose_grid([[None]])


def test_side_view_camera_looks_at_the_target():
    from core import figure as F

    target, cam = np.array([1.0, 2.0, 0.8]), np.array([1.0, -1.0, 1.5])
    m = F.side_view_cam2world(target, cam, distance=2.5, angle_deg=90.0, height=0.0)
    r = m[:3, :3]
    assert np.allclose(r.T @ r, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(r), 1.0)
    eye = m[:3, 3]
    assert np.isclose(np.linalg.norm(eye - target), 2.5)
    assert np.allclose(r[:, 2], (target - eye) / 2.5)  # OpenCV z = forward, at the target
    assert r[2, 1] < 0  # image y (down) points down in the world (z up)
    d0 = (target - cam)[:2] / np.linalg.norm((target - cam)[:2])
    assert abs(float(d0 @ (target - eye)[:2])) < 1e-9  # 90 degrees beside the camera's view


def _jobs_module():
    return H.load_module(ROOT / "fz_blender_addon" / "jobs.py", "fz_jobs")


def test_job_runs_in_a_thread_reports_and_cancels():
    import threading
    import time

    jobs = _jobs_module()
    gate = threading.Event()

    def work(progress, should_stop):
        for i in range(3):
            progress(i + 1, 3, f"step {i}")
            if i == 0:
                gate.wait(5)
            if should_stop():
                return "stopped"
        return "done"

    job = jobs.Job("t", work).start()
    assert jobs.busy()
    with pytest.raises(jobs.JobBusy):
        jobs.Job("second", work).start()
    job.cancel()
    gate.set()
    assert job.join(5)
    events = job.poll()
    assert [e[0] for e in events] == ["progress", "done"] and events[-1][1] == "stopped"
    assert not jobs.busy()

    def failing(progress, should_stop):
        raise ValueError("boom")

    job = jobs.Job("f", failing).start()
    job.join(5)
    ev = job.poll()
    assert ev[0][0] == "error" and isinstance(ev[0][1], ValueError) and "boom" in ev[0][2]
    assert jobs.Job("s", lambda p, s: (p(1, 1, "x"), 42)[1]).run_sync() == 42
    with pytest.raises(ValueError):
        jobs.Job("s", failing).run_sync()
    time.sleep(0)
    assert not jobs.busy()


def test_overrides_for_several_methods():
    if not ROOT.name.isidentifier():
        pytest.skip(f"the repository folder {ROOT.name!r} is not importable as a package")
    sys.path.insert(0, str(ROOT.parent))
    try:
        tasks = importlib.import_module(f"{ROOT.name}.fz_blender_addon.tasks")
    finally:
        sys.path.remove(str(ROOT.parent))
    assert tasks.parse_overrides("a=1; b=[1, 2]\nc=x") == ["a=1", "b=[1, 2]", "c=x"]
    # every method has every table: one list of overrides serves them all
    cfg = tasks.method_config("prox-d", overrides=["freezone.dim=24", "optim.max_iter=3"])
    assert cfg.freezone.dim == 24 and cfg.optim.max_iter == 3
    cfg = tasks.method_config("fz-tsv", "fast", ["freezone.dim=24"])
    assert cfg.freezone.dim == 24 and cfg.optim.max_outer == 1
    with pytest.raises(Exception, match="optim.bogus"):
        tasks.method_config("fz-tsv", overrides=["optim.bogus.x=1"])
