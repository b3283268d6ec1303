"""The picture of the sidebar panel (``tools/render_panel.py`` -> ``docs/panel.png``).

The tool runs in a child process (it imports bpy and registers the extension): it imports a
synthetic recording, fits it with the tests' quick config, selects the body, records every
panel's draw() with its ``UILayout`` stand-in, and paints the tree. The tests check the
recorded tree (the operators, properties and metrics the panels really draw) and the PNG.
"""
from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

import blender_harness as H

ROOT = Path(__file__).resolve().parent.parent
TOOL = ROOT / "tools" / "render_panel.py"
PANELS = ["FZ_PT_main", "FZ_PT_import", "FZ_PT_fit", "FZ_PT_analyse", "FZ_PT_body", "FZ_PT_advanced"]
OPERATORS = {"fz.import_scene", "fz.import_frame", "fz.fit_body", "fz.fit_sequence", "fz.compare_methods",
             "fz.compute_regions", "fz.render_figure", "fz.export_result"}


@pytest.fixture(scope="module")
def picture(tmp_path_factory):
    if importlib.util.find_spec("bpy") is None:
        pytest.skip("needs the bpy module")
    tmp = tmp_path_factory.mktemp("panel")
    png, tree = tmp / "panel.png", tmp / "tree.json"
    proc = subprocess.run([sys.executable, str(TOOL), "--fast", "--work", str(tmp / "work"), "--out", str(png),
                           "--tree", str(tree)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-6000:]
    return {"png": png, "tree": json.loads(tree.read_text()), "tree_path": tree, "tmp": tmp}


def _items(tree, kind, panel=None):
    panels = [p for p in tree["panels"] if panel is None or p["idname"] == panel]
    return H.panel_recorder().panel_items(panels, kind)


@pytest.mark.blender
def test_every_panel_is_recorded(picture):
    tree = picture["tree"]
    panels = {p["idname"]: p for p in tree["panels"]}
    assert list(panels) == PANELS
    assert sorted(tree["registered_panels"]) == sorted(PANELS)  # no registered panel left out
    for name, p in panels.items():
        assert p["error"] is None, p["error"]
        assert p["registered"] and p["poll"] and p["layout"]["children"], name  # the body is selected
        assert (p["space"], p["region"], p["category"]) == ("VIEW_3D", "UI", "FZ Fit")
    assert [n for n, p in panels.items() if p["parent"] == ""] == ["FZ_PT_main"]
    assert panels["FZ_PT_advanced"]["closed"] and not panels["FZ_PT_body"]["closed"]


@pytest.mark.blender
def test_tree_holds_the_operators_with_their_labels(picture):
    ops = _items(picture["tree"], "operator")
    assert {o["idname"] for o in ops} == OPERATORS
    for o in ops:
        assert o["exists"] and not o.get("bad_props"), o
        assert o["poll"], o  # nothing greys them out: data set, a body selected, no job running
        shown = o["label"] if o["text"] is None else o["text"]
        assert o["label"] and o["label"] in shown, o  # the button shows the operator's RNA label
    shown = {o["text"] or o["label"] for o in ops}
    assert {"Fit Body", "Fit Sequence", "Compare Methods", "Compute Regions", "Render Figure", "Export Result",
            "Import Scene", "Import Frame"} <= shown
    browse = {o["idname"]: o["props_set"] for o in ops if o["props_set"]}
    assert browse.pop("fz.import_scene") == {"use_file_browser": True}
    # the panel's settings handed to the operators (Render Figure's size, Export's formats)
    assert browse.pop("fz.render_figure") == {"cell_width": 320, "samples": 16, "regions": False}
    assert browse.pop("fz.export_result") == {"use_fbx": True, "use_gltf": False, "use_abc": True, "use_pkl": True,
                                              "use_npz": True}
    assert browse == {}


@pytest.mark.blender
def test_properties_come_from_the_rna(picture):
    tree = picture["tree"]
    main = {p["prop"]: p for p in _items(tree, "prop", "FZ_PT_main")}
    assert list(main) == ["data_root", "recording", "frames", "method"]
    assert [main[k]["name"] for k in main] == ["Data root", "Recording", "Frames", "Method"]
    assert main["data_root"]["value"] == tree["fixture"]["root"] and main["data_root"]["subtype"] == "DIR_PATH"
    assert main["recording"]["value"] == tree["fixture"]["recording"]
    items = main["method"]["items"]  # the engine's methods, the main three first
    assert main["method"]["display"] == "Ours" and items[:3] == ["Ours", "PROX-D", "SMPLify-D"] and len(items) >= 3
    assert all(p["exists"] for p in _items(tree, "prop"))
    toggles = {p["prop"]: p for p in _items(tree, "prop", "FZ_PT_analyse") if p["rna_type"] == "BOOLEAN"}
    assert {"show_free_zone", "show_shadow_volume"} <= set(toggles)
    assert all(toggles[k]["toggle"] for k in ("show_free_zone", "show_shadow_volume"))


@pytest.mark.blender
def test_metrics_box_shows_the_fit(picture):
    labels = [lbl["text"] for lbl in _items(picture["tree"], "label", "FZ_PT_body")]
    for needed in ("mean", "this frame", "NC ↑", "VNC ↑", "PM ↓", "Time ↓"):
        assert needed in labels, labels
    for key, pattern in (("NC ↑", r"\d+\.\d %"), ("VNC ↑", r"\d+\.\d %"), ("PM ↓", r"\d+\.\d mm"),
                         ("Time ↓", r"\d+\.\d s")):
        i = labels.index(key)
        mean, this = labels[i + 1], labels[i + 2]
        assert re.fullmatch(pattern, mean) and re.fullmatch(pattern, this), (key, mean, this)
    assert f"{picture['tree']['context']['active_object']}" in labels


@pytest.mark.blender
def test_png_is_a_drawn_panel(picture):
    from PIL import Image

    img = np.asarray(Image.open(picture["png"]).convert("RGB")).astype(np.float64)
    h, w, _ = img.shape
    assert w == 600 and h > 1000  # 300 logical pixels at 2x, every panel open but Advanced
    assert img.std() > 10 and len(np.unique(img.reshape(-1, 3), axis=0)) > 100
    lum = img.mean(axis=2)
    assert 0.005 < (lum > 180).mean() < 0.2  # text on a dark theme
    assert (lum < 90).mean() > 0.5
    caption = lum[int(h * 0.93):]
    assert caption.std() > 5  # the caption's text at the bottom


@pytest.mark.blender
def test_tree_renders_again_without_bpy(picture):
    again = picture["tmp"] / "again.png"
    proc = subprocess.run([sys.executable, "-I", str(TOOL), "--from-tree", str(picture["tree_path"]), "--out",
                           str(again)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    from PIL import Image

    a = np.asarray(Image.open(picture["png"]).convert("RGB"))
    b = np.asarray(Image.open(again).convert("RGB"))
    assert a.shape == b.shape and np.array_equal(a, b)


def test_tool_and_picture_stay_out_of_the_extension():
    manifest = tomllib.loads((ROOT / "blender_manifest.toml").read_text())
    excluded = manifest["build"]["paths_exclude_pattern"]
    assert "/tools/" in excluded and "/docs/" in excluded
    assert (ROOT / "docs" / "panel.png").is_file()
    assert "docs/panel.png" in (ROOT / "README.md").read_text()
