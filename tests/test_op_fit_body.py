"""Fit Body / Fit Sequence in Blender, as an animator uses the result: an upright rest pose at
the armature's origin, the placement on the armature object, re-runs replacing their own result
(``blender_animator``: one headless child per session, on a recording with a 29-character name)."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blender_animator as A  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.skipif(importlib.util.find_spec("bpy") is None,
                                                      reason="needs the bpy module")]


@pytest.fixture(scope="module")
def facts(tmp_path_factory, anny_model):
    return A.animator_run(tmp_path_factory, model=anny_model)


def test_rest_pose_upright_at_the_origin(facts):
    for step in ("fit_sequence", "fit_body"):
        r = facts[step]["rig"]
        assert r["rest_head_z"] - r["rest_feet_z"] > 1.0, r  # z up: the head a metre above the feet at rest
        assert abs(r["rest_feet_z"]) < 1e-4  # standing on the armature's origin
        assert np.linalg.norm(r["root_head"][:2]) < 1e-4 and 0.5 < r["root_head"][2] < 1.3  # root above it
        assert r["rest_front_y"] < -abs(r["rest_back_y"])  # facing -y
        for z in r["spine_z_axes"]:
            assert z[1] < -0.7, r["spine_z_axes"]  # roll: the spine and neck bones' z axes to the front


def test_placement_on_the_armature_object(facts):
    r = facts["fit_sequence"]["rig"]
    loc, root = np.asarray(r["object_location"]), np.asarray(r["world_root_frame1"])
    assert np.linalg.norm(loc[:2] - root[:2]) < 1e-4  # under the body at its first frame
    assert np.linalg.norm(loc) > 0.5  # not at the world origin: the body stands in the room
    rot = np.asarray(r["object_rotation"])
    assert np.allclose(rot[2], [0, 0, 1], atol=1e-6)  # turned about z only: stays upright


def test_bones_point_at_their_children(facts):
    r = facts["fit_sequence"]["rig"]
    assert r["tails_at_child"] == r["with_far_child"] > 50 and r["min_bone_length"] > 0.005
    assert len(set(r["bone_names"])) == r["bone_count"] > 20 and max(map(len, r["bone_names"])) <= 63


def test_deformed_mesh_equals_the_fit(facts):
    assert facts["fit_sequence"]["rig"]["skin_error"] < 1e-5  # metres, world frame, every frame
    assert facts["fit_body"]["ply_error"] < 1e-5  # = the engine's ply of the frame (0.01 mm)


def test_fit_sequence_twice_replaces_in_place(facts):
    s, rec = facts["fit_sequence"], facts["fixture"]["recording"]
    assert s["call"]["error"] is None and s["again"]["error"] is None
    assert s["sequence_bodies"] == [f"fz-tsv {rec}"] and s["rigs"] == 1 and s["uid_changed"]
    assert s["leftover"] == [] and s["names_within_63"]


def test_fit_body_twice_leaves_one_body_per_method_and_recording(facts):
    f, rec = facts["fit_body"], facts["fixture"]["recording"]
    assert f["first"]["error"] is None and f["second"]["error"] is None
    assert f["name"] == f"fz-tsv {rec} frame 2"  # the second run (time cursor on frame 2) replaced the first
    assert f["per_role"] == {f"fz-tsv {rec} frame": 1, f"fz-tsv {rec} sequence": 1}
    assert f["rigs"] == 2
