"""The preferences' external engine: Fit Body runs ``fz fit`` in another interpreter, as a child.

The "external engine" here is this virtual environment's own python (it has the engine's
dependencies). One Blender child (``tests/extension_child.py --external``, the extension
registered from its source folder) checks bad interpreters first (each must give a clear error
and leave nothing behind), then fits one synthetic frame through the external engine, then the
same frame in-process for comparison.
"""
from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
import blender_harness as H  # noqa: E402

pytestmark = [pytest.mark.blender,
              pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="needs the bpy module")]

BAD = {  # case -> a piece of the error message
    "missing": "external engine: file not found",
    "folder": "external engine: a folder, not a Python interpreter",
    "not_executable": "external engine: not executable",
    "not_python": "external engine: does not run as Python",
    "no_torch": "external engine: cannot import torch",
}


@pytest.fixture(scope="module")
def run(tmp_path_factory, anny_model):
    work = tmp_path_factory.mktemp("external")
    fx = H.build_fit_fixture(work / "data", model=anny_model)
    notes = work / "notes.txt"
    notes.write_text("not a program\n")
    no_torch = work / "no_torch"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(no_torch)], check=True, timeout=120)
    settings = {
        "source": str(ROOT), "work": str(work), "data_root": fx["root"], "recording": fx["recording"],
        "overrides": H.FAST_OVERRIDES, "python": sys.executable, "results_root": str(work / "results"),
        "bad_pythons": {"missing": str(work / "no_such_python"), "folder": str(work),
                        "not_executable": str(notes), "not_python": "/bin/false",
                        "no_torch": str(no_torch / "bin" / "python")},
    }
    (work / "settings.json").write_text(json.dumps(settings))
    env = dict(os.environ)
    env["BLENDER_USER_RESOURCES"] = str(work / "blender_user")
    env.setdefault("FZ_CACHE_DIR", str(Path.home() / ".cache" / "fz_fit"))  # the warm cache (as `make test`)
    out = work / "facts.json"
    proc = subprocess.run([sys.executable, str(TESTS / "extension_child.py"), "--external", str(work / "settings.json"),
                           str(out)], cwd=str(work), env=env, capture_output=True, text=True, timeout=400)
    facts = json.loads(out.read_text()) if out.is_file() else None
    assert proc.returncode == 0 and facts is not None, proc.stderr[-6000:]
    assert facts["errors"] == {}, "\n".join(f"--- {k}\n{v}" for k, v in facts["errors"].items())
    return {"facts": facts, "fixture": fx, "work": work, "stdout": proc.stdout, "settings": settings}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_external_engine_is_a_clear_error(run, case):
    f = run["facts"]["bad"][case]
    python = run["settings"]["bad_pythons"][case]
    for what in ("check", "fit"):
        err = f[what]["error"]
        assert f[what]["result"] is None and err and err.startswith("Error: "), f
        assert BAD[case] in err and python in err, err  # what is wrong, and with which file
    assert f["left_behind"] == {}  # no object, mesh, armature, action or collection


def test_check_reports_the_engine(run):
    g = run["facts"]["good"]
    assert g["check"] == {"result": ["FINISHED"], "error": None}


def test_fit_body_runs_in_the_external_engine(run):
    g = run["facts"]["good"]
    assert g["fit"] == {"result": ["FINISHED"], "error": None}
    assert g["in_process_calls"] == []  # the in-process fit loop never ran
    b = g["body"]
    assert b["exists"] and b["in_scene"] and b["type"] == "MESH" and b["rig_type"] == "ARMATURE"
    assert b["frames"] == [run["fixture"]["frames"][0]]
    # the child wrote PROX-layout results, and its run.json names the child's interpreter
    out = run["work"] / "results" / "fz-tsv"
    rec, frame = run["fixture"]["recording"], run["fixture"]["frames"][0]
    assert (out / rec / "results" / frame / "000.pkl").is_file()
    assert (out / rec / "metrics" / f"{frame}.json").is_file()
    info = json.loads((out / "run.json").read_text())
    assert info["method"] == "fz-tsv" and rec in info["recordings"]
    assert "optim.max_iter=1" in info["overrides"]  # the scene's overrides reached the child


def test_without_the_preference_the_fit_runs_in_process(run):
    p = run["facts"]["in_process"]
    assert p["fit"] == {"result": ["FINISHED"], "error": None}
    assert p["in_process_calls"] == [run["fixture"]["recording"]]
    assert p["body"]["exists"]


def test_unregisters_cleanly(run):
    assert run["facts"]["classes_left"] == []
