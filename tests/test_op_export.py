"""Export Result in Blender: a folder per body, re-imports with Blender's default options
(FBX, glTF, Alembic) that show the same frames and vertices, no silent replacing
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


@pytest.fixture(scope="module")
def export(tmp_path_factory, anny_model):
    return A.animator_run(tmp_path_factory, model=anny_model)["export"]


def test_two_bodies_exported_in_a_row_keep_both(export):
    assert [c["error"] for c in export["calls"]] == [None, None]
    files = export["files"]
    assert len(files) == 2
    folders = {name: {f.split("/")[0] for f in fs} for name, fs in files.items()}
    assert all(len(f) == 1 for f in folders.values())  # each body in a folder of its own ...
    assert len(set.union(*folders.values())) == 2  # ... and not the same one
    for name, fs in files.items():
        stem = name.replace(" ", "_")
        for ext in (".fbx", ".glb", ".abc", ".npz"):
            assert f"{stem}/{stem}{ext}" in fs, (name, fs)
        assert f"{stem}/fz_export.json" in fs
        assert sum(f.endswith("000.pkl") for f in fs) == len(export["frames"][name])


def test_reimports_with_blender_defaults_match(export):
    for name, kinds in export["roundtrip"].items():
        frames = export["frames"][name]
        for kind, r in kinds.items():
            assert r["call"]["error"] is None, (name, kind, r)
            assert len(r["errors"]) == len(frames) and max(r["errors"]) < 1e-3, (name, kind, r)  # metres
        for kind in ("fbx", "gltf"):  # every key back on its own frame (a take from frame 1)
            assert kinds[kind]["key_range"] == [1.0, float(max(frames))], (name, kind)
            assert kinds[kind]["bones"] == export["bones"] and kinds[kind]["actions"] == 1, (name, kind)
        assert kinds["fbx"]["types"] == ["ARMATURE", "MESH"]
        assert "MESH" in kinds["abc"]["types"]


def test_exporting_over_another_build_asks_first(export):
    assert export["same_again"]["error"] is None  # the same body again: its files replaced
    assert "tick Overwrite" in export["refit"]["error"]  # a re-fit of it: not silently
    assert export["forced"]["error"] is None


def test_exported_files_readable_by_the_group(export):
    assert export["file_modes"] == ["0o644"]
