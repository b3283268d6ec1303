"""Import Capture in Blender (the bpy module, one headless child): a plain capture folder becomes
a dataset, the scene settings point at it, its room and camera are in the scene; a bad capture
is reported naming the file and leaves neither files nor objects behind.

The child swaps the built-in MediaPipe detector for ``capture_fixtures.RedDetector`` (the
captures are ray-cast boxes, which MediaPipe does not take for a person): the operator's work
goes through the same ``choose_detector.load_detector`` call."""
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
pytestmark = [pytest.mark.blender, pytest.mark.skipif(importlib.util.find_spec("bpy") is None,
                                                      reason="needs the bpy module")]


def _child(work: Path, out: Path) -> None:
    import os
    import time
    import traceback

    os.environ["BLENDER_USER_RESOURCES"] = str(work / "blender_user")
    sys.path.insert(0, str(TESTS))
    sys.path.insert(0, str(TESTS.parent))
    facts: dict = {"errors": {}}
    import bpy  # noqa: I001 - bpy first: it puts Blender's own modules (addon_utils) on the path
    import addon_utils

    import blender_harness as H
    from capture_fixtures import RedDetector, write_plain_capture, write_record3d

    try:
        H.register_from_source(bpy, work)
        addon_utils.enable(H.MODULE, default_set=True)
        import importlib

        chooser = importlib.import_module(f"{H.MODULE}.core.capture.choose_detector")
        chooser.load_detector = lambda name: RedDetector()
        cap = write_plain_capture(work / "cap", frames=2)
        scene = bpy.context.scene
        before = len(bpy.data.objects)
        t0 = time.monotonic()
        facts["good"] = H.call_operator(bpy.ops.fz.import_capture, directory=str(cap.root),
                                        output=str(work / "data"))
        facts["seconds"] = time.monotonic() - t0
        facts["data_root"] = scene.fz_fit.data_root
        facts["recording"] = scene.fz_fit.recording
        facts["files"] = sorted(p.name for p in (work / "data").iterdir()) if (work / "data").is_dir() else []
        facts["new_objects"] = sorted(o.get("fz_kind", o.type) for o in bpy.data.objects)[:10]
        facts["objects_added"] = len(bpy.data.objects) - before
        cam = next(o for o in scene.objects if o.type == "CAMERA" and o.get("fz_scene"))
        facts["backgrounds"] = [{"file": bg.image.filepath if bg.image else None,
                                 "source": bg.image.source if bg.image else None, "shown": bg.show_background_image,
                                 "frames": bg.image_user.frame_duration, "flip_x": bg.use_flip_x}
                                for bg in cam.data.background_images]
        # a bad capture: no intrinsics.json
        bad = write_plain_capture(work / "bad", frames=1)
        (bad.root / "intrinsics.json").unlink()
        n = len(bpy.data.objects)
        facts["bad"] = H.call_operator(bpy.ops.fz.import_capture, directory=str(bad.root),
                                       output=str(work / "bad_data"))
        facts["bad_objects_added"] = len(bpy.data.objects) - n
        facts["bad_written"] = (work / "bad_data").exists() or any(p.name.startswith(".bad_data") for p in work.iterdir())
        facts["settings_kept"] = scene.fz_fit.data_root == str(work / "data")
        # a Record3D file chosen in the file browser (which sets both the folder and the file)
        r3d = write_record3d(write_plain_capture(work / "cap1", frames=1), work / "take.r3d")
        facts["r3d"] = H.call_operator(bpy.ops.fz.import_capture, directory=str(work), filepath=str(r3d),
                                       import_room=False)
        facts["r3d_report"] = (work / "take_fz" / "capture.json").is_file()
        facts["r3d_data_root"] = scene.fz_fit.data_root
    except Exception:
        facts["errors"]["child"] = traceback.format_exc()
    finally:
        try:
            addon_utils.disable(H.MODULE, default_set=True)
        except Exception:
            facts["errors"]["disable"] = traceback.format_exc()
        out.write_text(json.dumps(facts, default=str))


def test_import_capture_operator(tmp_path):
    out = tmp_path / "facts.json"
    proc = subprocess.run([sys.executable, __file__, "--child", str(tmp_path), str(out)], cwd=str(tmp_path),
                          capture_output=True, text=True, timeout=300)
    assert out.is_file(), proc.stderr[-4000:]
    f = json.loads(out.read_text())
    assert f["errors"] == {}, "\n".join(f["errors"].values())
    assert f["good"]["error"] is None and f["good"]["result"] == ["FINISHED"], f["good"]
    assert f["data_root"] == str(tmp_path / "data") and f["recording"] == "Capture_00001_01"
    assert {"calibration", "recordings", "keypoints", "cam2world", "scenes", "capture.json"} <= set(f["files"])
    assert f["objects_added"] == 2, f["new_objects"]  # the room and the colour camera (Import Scene)
    # behind the camera view: the colour image (hidden) and the keypoint pictures, one per frame
    plain, kp = f["backgrounds"]
    assert plain["source"] == "FILE" and not plain["shown"] and plain["flip_x"]
    assert kp["shown"] and kp["source"] == "SEQUENCE" and kp["frames"] == 2 and not kp["flip_x"]
    assert kp["file"].endswith("keypoints_preview/Capture_00001_01/keypoints_00001.jpg")
    assert "intrinsics.json: file not found" in (f["bad"]["error"] or ""), f["bad"]
    assert f["bad_objects_added"] == 0 and not f["bad_written"] and f["settings_kept"]
    assert f["r3d"]["result"] == ["FINISHED"], f["r3d"]
    assert f["r3d_report"] and f["r3d_data_root"] == str(tmp_path / "take_fz")  # <file>_fz beside it


if __name__ == "__main__" and len(sys.argv) == 4 and sys.argv[1] == "--child":
    _child(Path(sys.argv[2]), Path(sys.argv[3]))
