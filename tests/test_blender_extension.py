"""The Blender extension, registered from its source folder with the bpy module.

All Blender work happens in one child process (``tests/blender_harness.py``: one Blender per
process, and a process must unregister before it exits); the tests here assert on what it reports.
Also: the extension zip, built and validated with Blender's own tool, and installed from disk.
"""
from __future__ import annotations

import importlib.util
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
import blender_harness as H  # noqa: E402

pytestmark = [
    pytest.mark.blender,
    pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="needs the bpy module"),
]

KINECT = {"fx": 1060.53, "fy": 1060.38, "cx": 951.30, "cy": 536.77, "width": 1920, "height": 1080}
DATA_KINDS = ("objects", "meshes", "cameras", "images", "materials", "collections", "node_groups")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return H.checked(H.run_harness(tmp_path_factory.mktemp("blender"), timeout=150))


@pytest.fixture(scope="module")
def facts(run):
    return H.facts_of(run)


def _added(step: dict) -> dict:
    return {k: step["after"][k] - step["before"][k] for k in DATA_KINDS}


# -- registration -------------------------------------------------------------------------------
def test_registers_as_an_extension(facts):
    reg = facts["registration"]
    assert reg["module"] == H.MODULE
    assert reg["prefs_idname"] == H.MODULE  # the top package, computed, not hard-coded
    assert reg["prefs"] == {"body_model": "anny", "smplx_model_dir": "", "quality": "balanced"}
    assert reg["prefs_enums"] == {"body_model": ["anny", "smplx"],
                                  "quality": ["balanced", "best", "fast"]}
    assert reg["scene_props"] == {"data_root": "", "recording": "", "frames": "0", "method": "fz-tsv"}
    from core.fit.config import METHODS

    assert sorted(reg["method_enum"]) == sorted(METHODS)  # the engine's one list of methods
    assert all(reg["operators"].values()), reg["operators"]


def test_sidebar_panel(facts):
    reg = facts["registration"]
    assert reg["panel"] == {"space": "VIEW_3D", "region": "UI", "category": "FZ Fit"}
    assert reg["panel_props"] == ["data_root", "recording", "frames", "method"]
    assert reg["panel_bad_props"] == []
    # every button is an operator that exists, and the properties it sets exist on it
    assert set(reg["panel_operators"]) == {"fz.import_scene", "fz.import_frame", "fz.import_capture"}
    assert all(v["exists"] and v["props_ok"] for v in reg["panel_operators"].values()), reg["panel_operators"]


def test_recording_search_and_cache_dir(facts):
    reg = facts["registration"]
    assert reg["recording_search"] == {"found": [H.REC, H.REC_PARTIAL], "bad_root": []}
    if reg["fz_cache_env"]:
        assert reg["cache_dir"] is None  # $FZ_CACHE_DIR wins
    else:
        assert reg["cache_dir"].startswith(reg["user_resources"])  # the extension's user folder


def test_unregisters_cleanly(facts):
    assert facts["unregistered"] == {"classes_left": [], "operator_gone": True, "scene_pointer_left": False,
                                     "addon_left": False}


# -- import scene -------------------------------------------------------------------------------
def test_import_scene_builds_room_and_camera(facts):
    s = facts["import_scene"]
    assert s["call"] == {"result": ["FINISHED"], "error": None}
    assert _added(s) == {"objects": 2, "meshes": 1, "cameras": 1, "images": 1, "materials": 1,
                         "collections": 1, "node_groups": 0}
    assert s["collection"] == f"FZ {H.SCENE}"
    assert s["objects"] == {H.SCENE: "MESH", f"{H.SCENE} camera": "CAMERA"}
    assert (s["room_vertices"], s["room_faces"]) == (s["ref_vertices"], s["ref_faces"])
    assert s["room_vertex_error"] < 1e-6 and s["room_matrix_identity"]  # world frame, as in the ply
    assert s["scene_camera"] == f"{H.SCENE} camera"


def test_import_scene_camera_intrinsics_and_pose(facts):
    s = facts["import_scene"]
    assert s["intrinsics"] == pytest.approx(KINECT)
    assert s["sensor_fit"] == "HORIZONTAL"
    assert s["lens"] == pytest.approx(KINECT["fx"] * s["sensor_width"] / KINECT["width"], rel=1e-6)
    assert s["shift"][0] == pytest.approx((959.5 - KINECT["cx"]) / 1920, abs=1e-6)
    assert s["shift"][1] == pytest.approx((KINECT["cy"] - 539.5) / 1920 * KINECT["fx"] / KINECT["fy"], abs=1e-6)
    assert s["resolution"] == [1920, 1080]
    assert s["camera_position_error"] < 1e-5
    assert s["camera_view_dir_error"] < 1e-5  # Blender's -z = OpenCV's z (forward)
    assert s["camera_up_error"] < 1e-5  # Blender's +y = OpenCV's -y


def test_looking_through_the_camera_lines_up_with_the_colour_image(facts):
    s = facts["import_scene"]
    assert s["projection_points"] == 400
    assert s["projection_error_px"] < 0.02  # Blender's camera = the pinhole model, to a fraction of a pixel
    assert s["projected_on_mask"] == 1.0  # the scan lands on the body mask
    assert s["background_body_hits"] > 0.95  # ... and on the body in the (mirrored) background


def test_import_scene_background_image(facts):
    s = facts["import_scene"]
    bg = s["background"]
    assert bg is not None
    assert Path(bg["filepath"]) == Path(s["expected_background"])  # the selected frame (frames = "1")
    assert bg["size"] == [1920, 1080]
    assert bg["flip_x"] is True  # PROX's calibration is in the mirrored image frame
    assert bg["shown"] and bg["frame_method"] == "STRETCH"


def test_import_scene_from_a_ply_file(facts):
    s = facts["import_scene_file"]
    assert s["guess"] == {"result": ["FINISHED"], "error": None}
    assert s["explicit"] == {"result": ["FINISHED"], "error": None}
    assert s["mid"]["cameras"] - s["before"]["cameras"] == 1  # cam2world found next to the ply
    assert s["after"]["cameras"] == s["mid"]["cameras"]  # the same scene again: its room and camera reused
    assert s["mid"]["images"] == s["before"]["images"]  # no recording: no background


def test_camera_conversion_with_non_square_pixels(facts):
    assert facts["camera_unit"]["projection_error_px"] < 0.02


# -- import frame -------------------------------------------------------------------------------
def test_import_frame_point_cloud(facts):
    f = facts["import_frame"]
    assert f["call"] == {"result": ["FINISHED"], "error": None}
    assert f["object"] == f"{H.REC} {H.frame_name(1)}"
    assert f["collection"] == f"FZ {H.REC}" and f["in_collection"]
    assert f["type"] == "MESH" and f["edges"] == 0 and f["faces"] == 0
    assert f["scan_points"] > 1000
    assert f["vertices"] == f["scan_points"]
    assert f["vertex_error"] < 1e-6 and f["matrix_identity"]  # Frame.scan_world, world frame
    assert f["color_attribute"] == ["BYTE_COLOR", "POINT"]
    assert f["color_error"] <= 1.0 / 255 + 1e-6
    assert f["materials"] == ["FZ scan"] and f["material_uses_attribute"]
    assert f["modifiers"] == [["NODES", "FZ points (FZ scan)"]]
    assert f["evaluated_pointclouds"] == [["POINTCLOUD", f["scan_points"]]]  # renders as points
    assert f["props"] == {"fz_recording": H.REC, "fz_frame": H.frame_name(1), "fz_scene": H.SCENE, "fz_kind": "scan"}
    assert _added(f) == {"objects": 1, "meshes": 1, "cameras": 0, "images": 0, "materials": 1,
                         "collections": 1, "node_groups": 1}


def test_import_frame_range(facts):
    f = facts["import_frame_range"]
    assert f["call"] == {"result": ["FINISHED"], "error": None}
    assert _added(f) == {"objects": 3, "meshes": 3, "cameras": 0, "images": 0, "materials": 0,
                         "collections": 0, "node_groups": 0}  # material, node group, collection reused
    counts = [v["scan_points"] for v in f["frames"].values()]
    assert len(set(counts)) == 3  # the fixture's frames differ
    assert all(v["vertices"] == v["scan_points"] for v in f["frames"].values()), f["frames"]
    assert f["collection_objects"] == 4 and f["collections_named_rec"] == 1


def test_import_frame_range_skips_a_broken_frame(facts):
    f = facts["import_frame_partial"]
    assert f["call"] == {"result": ["FINISHED"], "error": None}
    assert f["objects"] == f["expected"]


def test_scan_renders_in_cycles(facts):
    r = facts["render"]
    assert r["covered_pixels"] > 20  # of 96 x 54: the points show up through the imported camera


# -- bad input -----------------------------------------------------------------------------------
FAILURES = {  # case -> a piece of the error message
    "empty_root_scene": "set the data root",
    "empty_root_frame": "set the data root",
    "wrong_folder_scene": "no_such_folder: dataset folder not found",
    "wrong_folder_frame": "no_such_folder: dataset folder not found",
    "not_a_dataset": "missing folder",
    "missing_scene": "scenes/Nowhere.ply: file not found",
    "missing_cam2world_frame": "cam2world/Nowhere.json: file not found",
    "missing_recording_scene": "recording not found",
    "missing_recording_frame": "recording not found",
    "frame_out_of_range": "index out of range",
    "unknown_frame": "unknown frame name",
    "broken_depth": f"Depth/{H.frame_name(2)}.png",
    "empty_scan": "the body scan is empty (empty_mask)",
    "no_frame_loads": "none of the 2 selected frames",
    "missing_ply_file": "Nope.ply: file not found",
    "inject_camera": "injected failure",
    "inject_background": "injected failure",
    "inject_commit": "injected failure at commit",
    "inject_second_scan": "injected failure",
}


@pytest.mark.parametrize("case", sorted(FAILURES))
def test_bad_input_reports_an_error_and_leaves_nothing(facts, case):
    f = facts["failures"][case]
    assert f["result"] is None
    assert f["error"] and f["error"].startswith("Error: ") and FAILURES[case] in f["error"], f["error"]
    # no new objects / meshes / cameras / images / materials / collections / node groups, no link
    # into the scene, scene camera, resolution and pixel aspect unchanged
    assert f["left_behind"] == {}


def test_blender_tests_are_quick(run):
    assert run["seconds"] < 60, run["facts"]["timings"]


# -- the extension zip ------------------------------------------------------------------------------
def _build_module():
    return H.load_module(ROOT / "tools" / "build_extension.py", "build_extension")


@pytest.fixture(scope="module")
def built_zip(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "build_extension.py"), "--output-dir", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    zips = [Path(line) for line in proc.stdout.split()]
    assert len(zips) == 1 and zips[0].is_file()
    return zips[0]


def test_build_extension_zip(built_zip):
    names = zipfile.ZipFile(built_zip).namelist()
    for required in ("blender_manifest.toml", "__init__.py", "fz_blender_addon/registration.py",
                     "fz_blender_addon/convert.py", "operators/import_scene.py", "operators/import_frame.py",
                     "core/__init__.py", "core/data/prox.py"):
        assert required in names
    bad = [n for n in names if {"tests", ".venv", "__pycache__", ".git", "tools"} & set(n.split("/"))
           or n.endswith(".pyc")]
    assert bad == []
    _build_module().validate(built_zip)  # Blender's validator accepts the zip itself


def test_build_tool_rejects_a_zip_with_tests(tmp_path):
    bad = tmp_path / "bad.zip"
    with zipfile.ZipFile(bad, "w") as z:
        z.writestr("blender_manifest.toml", "")
        z.writestr("__init__.py", "")
        z.writestr("tests/test_x.py", "")
    mod = _build_module()
    with pytest.raises(mod.BuildError, match="tests/test_x.py"):
        mod.check_zip(bad)


@pytest.mark.slow
def test_built_zip_installs_and_imports(built_zip, tmp_path):
    result = H.run_zip_install(built_zip, tmp_path, timeout=120)
    assert result["returncode"] == 0, result["stderr"]
    f = result["facts"]
    assert f["errors"] == {}, f["errors"]
    assert f["install"] == ["FINISHED"] and f["enabled"]
    assert f["prefs_idname"] == f"bl_ext.user_default.{H.EXTENSION_ID}"
    assert f["import_scene"] == ["FINISHED"] and f["import_frame"] == ["FINISHED"]
    assert f["objects"] == sorted([H.SCENE, f"{H.SCENE} camera", f"{H.REC} {H.frame_name(1)}"])
    assert "/extensions/user_default/" in f["engine_file"]  # ran from the installed copy
    assert f["classes_left"] == []


def test_fixture_is_prox_layout(tmp_path):
    """The fixture reads back through the engine's reader with the Kinect colour intrinsics."""
    from core.data.prox import ProxDataset

    ds = ProxDataset(H.build_fixture(tmp_path))
    assert ds.recordings() == sorted([H.REC, H.REC_PARTIAL, H.REC_NO_SCENE])
    assert ds.scene_name(H.REC) == H.SCENE
    intr = ds.calibration().color_intrinsics
    assert (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height) == tuple(KINECT.values())
    frame = ds.load_frame(H.REC, ds.frames(H.REC)[0])
    assert frame.flags == [] and frame.keypoints.shape == (25, 3)
    assert len(frame.scan_world) > 1000
    assert np.allclose(frame.scan_cam[:, 2], H.BODY_DEPTH_M, atol=1e-3)
