"""Import Scene twice in Blender: the room and camera reused, the scene camera left alone
(``blender_animator``: one headless child per session)."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blender_animator as A  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.skipif(importlib.util.find_spec("bpy") is None,
                                                      reason="needs the bpy module")]


def test_import_scene_twice_leaves_one_room(tmp_path_factory, anny_model):
    s = A.animator_run(tmp_path_factory, model=anny_model)["import_scene"]
    assert s["first"]["error"] is None and s["second"]["error"] is None
    assert s["rooms"] == 1 and s["cameras"] == 1
    assert s["scene_camera"] == "User camera" and s["resolution_kept"]  # the user's choice kept
    assert s["collections"].count(f"FZ {A.LONG_SCENE}") == 1
