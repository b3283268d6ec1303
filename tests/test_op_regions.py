"""Compute Regions in Blender with one of PROX's real recording names (29 characters): whole,
unique names within Blender's 63 (``blender_animator``: one headless child per session)."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blender_animator as A  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.skipif(importlib.util.find_spec("bpy") is None,
                                                      reason="needs the bpy module")]


def test_region_names_stay_whole_with_a_long_recording_name(tmp_path_factory, anny_model):
    r = A.animator_run(tmp_path_factory, model=anny_model)["regions"]
    assert len(A.LONG_REC) == 29
    assert r["call"]["error"] is None
    assert r["names"] == sorted([f"{A.LONG_REC} f1 free zone", f"{A.LONG_REC} f1 TSV"])
    assert max(r["name_lengths"]) <= 63 and r["collections"] == [f"FZ regions {A.LONG_REC}"]


def test_regions_sparse_and_keyed_per_frame(tmp_path_factory, anny_model):
    r = A.animator_run(tmp_path_factory, model=anny_model)["regions"]
    assert max(r["computed"]) > r["limit"]  # the free zone of the fixture has more than is shown
    assert r["shown_points"] == [min(n, r["limit"]) for n in r["computed"]]
    assert r["shown"] == [[True, False], [True, False]]  # frame 1's regions: at frame 1 only
    assert r["radius"] == [0.01, 0.01]  # the panel's point size


def test_scans_keyed_per_frame(tmp_path_factory, anny_model):
    f = A.animator_run(tmp_path_factory, model=anny_model)["import_frame"]
    assert f["call"]["error"] is None and f["scans"] == 2
    assert f["shown"] == [[True, False], [False, True]]  # only the current frame's scan shows
