"""SMPL-X in Blender: Fit Body with the SMPL-X preference (``blender_smplx_child``: one headless
child) and ``batch_fit.py --body-model smplx``, both with the tests' synthetic SMPL-X file on the
tiny synthetic recording of ``blender_harness.build_fit_fixture``, one frame, a fast config."""
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from smplx_synthetic import write_synthetic_smplx

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blender_harness as H  # noqa: E402

from core.body.smplx_joints import NUM_VERTICES, SKELETON_NAMES  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.slow,
              pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="needs the bpy module")]
CHILD = Path(__file__).resolve().parent / "blender_smplx_child.py"


@pytest.fixture(scope="module")
def fixture(tmp_path_factory, anny_model):
    work = tmp_path_factory.mktemp("smplx_blender")
    fx = H.build_fit_fixture(work / "data", model=anny_model)
    fx["model"] = str(write_synthetic_smplx(work / "models" / "SMPLX_NEUTRAL.npz"))
    return fx


@pytest.fixture(scope="module")
def facts(fixture, tmp_path_factory):
    work = tmp_path_factory.mktemp("smplx_child")
    (work / "fixture.json").write_text(json.dumps(fixture))
    out = work / "facts.json"
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, str(CHILD), "--child", str(work / "fixture.json"), str(work), str(out)],
                          cwd=str(work), capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0 and out.is_file(), proc.stderr[-6000:]
    f = json.loads(out.read_text())
    assert f["errors"] == {}, "\n".join(f"--- {k}\n{v}" for k, v in f["errors"].items())
    f["seconds"] = time.monotonic() - t0
    return f


def test_fit_body_builds_an_smplx_armature_with_smplx_joint_names(facts, fixture):
    f = facts["fit_body"]
    assert f["import"]["error"] is None and f["call"]["error"] is None, f
    assert f["model"] == "smplx" and f["vertices"] == NUM_VERTICES
    assert sorted(f["bone_names"]) == sorted(SKELETON_NAMES) and f["root"] == "pelvis"  # SMPL-X's own 55 joints
    assert f["parents"]["left_hip"] == "pelvis" and f["parents"]["left_index1"] == "left_wrist"
    assert f["pkl_model"] == "smplx"
    for key in ("betas", "body_pose", "global_orient", "transl", "left_hand_pose", "right_hand_pose", "jaw_pose",
                "expression"):
        assert key in f["pkl_keys"], key


def test_smplx_rest_pose_upright_with_the_shape_baked_in(facts):
    f = facts["fit_body"]
    assert f["rest_height"] > 1.4 and abs(f["rest_feet_z"]) < 1e-4  # z up, standing on the origin
    assert np.linalg.norm(f["root_head"][:2]) < 1e-4 and 0.5 < f["root_head"][2] < 1.3  # pelvis above it
    assert f["rest_front_y"] < -abs(f["rest_back_y"])  # facing -y (toes and nose in front)
    assert f["rest_mesh_error"] < 1e-5  # the rest mesh is the engine's shaped rest mesh, upright
    assert any(abs(b) > 0 for b in f["betas"])  # ... for a fitted shape, not the template
    assert f["skin_error"] < 1e-5  # Blender's deformed mesh = the rig's skinning, world frame
    # the engine's mesh adds SMPL-X's pose correctives, which an armature does not have
    assert f["ply_error"] < 0.03


def test_smplx_body_exports(facts):
    e = facts["export"]
    assert e["call"]["error"] is None, e
    assert any(p.endswith(".fbx") for p in e["files"]) and any(p.endswith(".abc") for p in e["files"])
    assert any(p.endswith("000.pkl") for p in e["files"]) and any(p.endswith(".npz") for p in e["files"])
    assert e["fbx_import"]["error"] is None and set(SKELETON_NAMES) <= set(e["fbx_bones"])
    assert "left_hand_pose" in e["npz_keys"] and "betas" in e["npz_keys"]


def test_batch_fit_with_smplx(fixture, tmp_path):
    out = tmp_path / "fz-tsv"
    fast = [a for o in H.FAST_OVERRIDES for a in ("--set", o)]
    r = H.run_batch(["--data", fixture["root"], "--recording", fixture["recording"], "--frames", "0",
                     "--method", "fz-tsv", "--out", str(out), "--body-model", "smplx", "--model-path", fixture["model"],
                     *fast], tmp_path, timeout=300)
    assert r["returncode"] == 0, r["stderr"]
    assert "1 fitted, 0 skipped" in r["stderr"]
    from core.data import read_fit

    rec, f0 = fixture["recording"], fixture["frames"][0]
    fit = read_fit(out / rec / "results" / f0)
    assert fit["body_model"] == "smplx" and fit["body_pose"].shape == (1, 63)
    assert np.isfinite(fit["left_hand_pose"]).all() and fit["expression"].shape == (1, 10)
    assert json.loads((out / "run.json").read_text())["body_model"]["num_vertices"] == NUM_VERTICES
    assert (out / "blender" / f"{rec}.blend").stat().st_size > 10_000


def test_fit_body_with_smplx_in_the_external_engine(facts):
    e = facts["external"]
    assert e["call"]["error"] is None, e
    assert e["in_process_calls"] == 0  # the fit ran in the child, not in Blender
    assert e["model"] == "smplx" and sorted(e["bone_names"]) == sorted(SKELETON_NAMES)
    assert e["run_body_model"]["name"] == "smplx" and e["run_body_model"]["num_vertices"] == NUM_VERTICES
    assert e["pkl_model"] == "smplx" and e["hand_shape"] == [1, 45]
