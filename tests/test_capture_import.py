"""``fz capture import``: a plain capture folder in, a PROX-layout dataset out, with known answers
from ray-cast captures (tests/capture_fixtures.py): the person's scan lies on the person, the
floor is z = 0 with the camera at its true height, bad captures get errors naming the file.
The imports that write a whole dataset are marked slow; the refusals stay in the fast tier."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from core.capture.importer import ImportCancelled, import_capture
from core.data.prox import ProxDataset
from core.errors import FZError, InputFileError, ParameterError
from tests.capture_fixtures import (
    CAM_HEIGHT,
    PERSON_CENTER,
    PERSON_EXTENTS,
    RedDetector,
    room_mesh,
    true_cam2world,
    write_plain_capture,
)


def _box_distance(p_world: np.ndarray) -> np.ndarray:
    """(N,) metres from world points to the surface of the person box."""
    q = np.abs(p_world - PERSON_CENTER) - PERSON_EXTENTS / 2
    outside = np.linalg.norm(np.maximum(q, 0), axis=1)
    inside = np.minimum(q.max(1), 0)
    return np.abs(outside + inside)


def _check_dataset(out, frames: int):
    ds = ProxDataset(out)
    rec = ds.recordings()
    assert rec == ["Capture_00001_01"]
    names = ds.frames(rec[0])
    assert len(names) == frames
    c2w = ds.cam2world("Capture")
    # the floor is z = 0 with z up: the camera sits at its true height, looking 20 degrees down
    assert c2w[2, 3] == pytest.approx(CAM_HEIGHT, abs=0.02)
    fwd = c2w[:3, 2]
    assert np.degrees(np.arcsin(-fwd[2])) == pytest.approx(20.0, abs=1.0)
    # the imported world is the true one up to a turn about z and a shift on the floor
    T = true_cam2world() @ np.linalg.inv(c2w)
    assert abs(T[2, 3]) < 0.02 and np.allclose(T[:3, 2], [0, 0, 1], atol=0.02)
    for name in names:
        f = ds.load_frame(rec[0], name)
        assert f.keypoints is not None and f.keypoints[1, 2] == pytest.approx(0.9)
        assert len(f.scan_world) > 200
        p_true = f.scan_cam.astype(np.float64) @ true_cam2world()[:3, :3].T + true_cam2world()[:3, 3]
        d = _box_distance(p_true)
        assert np.percentile(d, 95) < 0.03, f"{name}: scan points off the person box (p95 {np.percentile(d, 95):.3f} m)"
    return ds


@pytest.mark.slow  # writes a dataset (a few seconds)
def test_registered_capture_round_trip(tmp_path):
    cap = write_plain_capture(tmp_path / "cap", frames=2)
    report = import_capture(cap.root, tmp_path / "data", RedDetector())
    assert report.frames == ["frame_00001", "frame_00002"] and not report.failed
    ds = _check_dataset(tmp_path / "data", 2)
    calib = ds.calibration()
    # the colour camera is scaled 4.5x onto 1920x1080 (320x240 -> 1440x1080, centred) with no distortion
    assert calib.color_intrinsics.fx == pytest.approx(cap.color_K[0, 0] * 4.5)
    assert calib.color_intrinsics.cx == pytest.approx((cap.color_K[0, 2] + 0.5) * 4.5 - 0.5 + 240)
    assert np.all(calib.color_intrinsics.dist == 0)
    info = json.loads((tmp_path / "data" / "capture.json").read_text())
    assert info["floor"]["camera_height_m"] == pytest.approx(CAM_HEIGHT, abs=0.02)
    # the room from the capture: its floor is at z = 0, and it never holds the person
    import trimesh

    scene = trimesh.load(tmp_path / "data" / "scenes" / "Capture.ply", process=False)
    top = np.asarray(scene.vertices)
    assert np.percentile(top[:, 2], 5) == pytest.approx(0.0, abs=0.35)  # the slab reaches 30 cm below the floor
    p_true = (top @ np.linalg.inv(ds.cam2world("Capture"))[:3, :3].T + np.linalg.inv(ds.cam2world("Capture"))[:3, 3])
    p_true = p_true @ true_cam2world()[:3, :3].T + true_cam2world()[:3, 3]
    assert np.mean(_box_distance(p_true) < 0.02) < 0.01


@pytest.mark.slow  # writes a dataset (a few seconds)
def test_depth_not_registered_to_colour(tmp_path):
    cap = write_plain_capture(tmp_path / "cap", frames=1, registered=False)
    import_capture(cap.root, tmp_path / "data", RedDetector())
    _check_dataset(tmp_path / "data", 1)


@pytest.mark.slow  # writes a dataset (a few seconds)
def test_frame_without_person_is_reported_and_the_rest_imported(tmp_path, capsys, monkeypatch):
    from core.cli import main

    cap = write_plain_capture(tmp_path / "cap", frames=3, person_in=[True, False, True])
    report = import_capture(cap.root, tmp_path / "data", RedDetector())
    assert report.failed == {"0001": "no person found by the red detector"}
    assert report.frames == ["frame_00001", "frame_00003"]
    assert ProxDataset(tmp_path / "data").frames("Capture_00001_01") == ["frame_00001", "frame_00003"]
    # nobody in any frame: an error, nothing written
    empty = write_plain_capture(tmp_path / "empty", frames=1, person_in=[False])
    with pytest.raises(FZError, match="found nobody in any of the 1 frames"):
        import_capture(empty.root, tmp_path / "none", RedDetector())
    assert not (tmp_path / "none").exists() and not list(tmp_path.glob(".none*"))
    # through the command line: bad usage of the detector name is exit 1 and names it
    assert main(["capture", "import", str(cap.root), "--out", str(tmp_path / "x"), "--detector", "nope"]) == 1
    assert "unknown detector 'nope'" in capsys.readouterr().err
    # a frame left out: exit 3, the frame named
    import core.capture.choose_detector as chooser

    monkeypatch.setattr(chooser, "load_detector", lambda name: RedDetector())
    assert main(["capture", "import", str(cap.root), "--out", str(tmp_path / "cli")]) == 3
    captured = capsys.readouterr()
    assert "0001: no person found by the red detector (frame left out)" in captured.err
    assert "2 of 3 frames imported" in captured.out and "fz fit --data" in captured.out


@pytest.mark.parametrize("problem, match", [
    ("no_intrinsics", "intrinsics.json: file not found"),
    ("bad_key", "missing key 'color.fy'"),
    ("count", "color/ has 2 frames and depth/ has 1"),
    ("color_size", "colour image is 100x80, intrinsics.json says 320x240"),
    ("depth_size", "depth image is 80x60, expected 160x120"),
    ("no_scale", "needs 'depth_scale'"),
    ("depth_8bit", "depth PNG must be single-channel 16-bit"),
    ("unregistered_aspect", "no 'depth' camera"),
])
def test_bad_captures_are_refused_naming_the_file(tmp_path, problem, match):
    import cv2

    cap = write_plain_capture(tmp_path / "cap", frames=2)
    intr_path = cap.root / "intrinsics.json"
    intr = json.loads(intr_path.read_text())
    if problem == "no_intrinsics":
        intr_path.unlink()
    elif problem == "bad_key":
        del intr["color"]["fy"]
        intr_path.write_text(json.dumps(intr))
    elif problem == "count":
        (cap.root / "depth" / "0001.png").rename(cap.root / "depth" / "other.png")
        (cap.root / "depth" / "other.png").unlink()
    elif problem == "color_size":
        assert cv2.imwrite(str(cap.root / "color" / "0001.png"), np.zeros((80, 100, 3), np.uint8))
    elif problem == "depth_size":
        assert cv2.imwrite(str(cap.root / "depth" / "0001.png"), np.zeros((60, 80), np.uint16))
    elif problem == "no_scale":
        del intr["depth_scale"]
        intr_path.write_text(json.dumps(intr))
    elif problem == "depth_8bit":
        assert cv2.imwrite(str(cap.root / "depth" / "0000.png"), np.zeros((120, 160), np.uint8))
    elif problem == "unregistered_aspect":
        for p in (cap.root / "depth").glob("*.png"):
            assert cv2.imwrite(str(p), np.zeros((100, 160), np.uint16))
    with pytest.raises(InputFileError, match=match):
        import_capture(cap.root, tmp_path / "data", RedDetector())
    assert not (tmp_path / "data").exists() and not list(tmp_path.glob(".data*"))


def test_output_is_never_overwritten_unasked_and_a_cancel_leaves_nothing(tmp_path):
    cap = write_plain_capture(tmp_path / "cap", frames=2)
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "keep.txt").write_text("mine")
    with pytest.raises(FZError, match="not empty"):
        import_capture(cap.root, tmp_path / "data", RedDetector())
    assert (tmp_path / "data" / "keep.txt").read_text() == "mine"
    calls = []
    with pytest.raises(ImportCancelled):
        import_capture(cap.root, tmp_path / "new", RedDetector(), should_stop=lambda: len(calls) > 0,
                       progress=lambda i, n, m: calls.append(i))
    assert calls == [1] and not (tmp_path / "new").exists() and not list(tmp_path.glob(".new*"))
    with pytest.raises(ParameterError, match="scene name"):
        import_capture(cap.root, tmp_path / "new", RedDetector(), scene="My_Room1")


@pytest.mark.slow  # writes a dataset (a few seconds)
def test_scene_none_writes_a_floor_and_says_to_fit_smplify_d(tmp_path):
    cap = write_plain_capture(tmp_path / "cap", frames=1)
    report = import_capture(cap.root, tmp_path / "data", RedDetector(), scene_mode="none")
    assert any("smplify-d" in n for n in report.notes)
    ds = ProxDataset(tmp_path / "data")
    scene = ds.load_scene("Capture")
    assert scene.vertices[:, 2].max() == pytest.approx(0.0, abs=1e-6)  # only the floor slab
    assert ds.cam2world("Capture")[2, 3] == pytest.approx(CAM_HEIGHT, abs=0.02)


def _write_mesh(path, V, F):
    import trimesh

    trimesh.Trimesh(V, F, process=False).export(path)


@pytest.mark.slow  # the alignment search takes about 10 s
def test_user_mesh_is_aligned_by_icp_and_a_wrong_one_refused(tmp_path):
    cap = write_plain_capture(tmp_path / "cap", frames=1)
    V, F = room_mesh(with_person=False)
    # the user's scan lives in its own frame: turned 70 degrees about z and shifted on the floor
    a = np.deg2rad(70)
    M = np.eye(4)
    M[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    M[:3, 3] = [1.5, -0.7, 0.0]
    _write_mesh(tmp_path / "room.ply", V @ M[:3, :3].T + M[:3, 3], F)
    report = import_capture(cap.root, tmp_path / "data", RedDetector(), scene_mode="mesh",
                            scene_mesh=tmp_path / "room.ply")
    assert report.alignment["rms_m"] < 0.02 and report.alignment["inlier_fraction"] > 0.9
    c2w = ProxDataset(tmp_path / "data").cam2world("Capture")
    expected = M @ true_cam2world()
    assert np.abs(c2w[:3, 3] - expected[:3, 3]).max() < 0.05
    assert np.degrees(np.arccos(np.clip((np.trace(c2w[:3, :3].T @ expected[:3, :3]) - 1) / 2, -1, 1))) < 2.0
    # a mesh of another room (a box 10 m away) does not align: refused naming the mesh
    import trimesh

    other = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    _write_mesh(tmp_path / "other.ply", np.asarray(other.vertices) + [0, 0, 0.5], np.asarray(other.faces))
    with pytest.raises(InputFileError, match="other.ply: the scene mesh does not align"):
        import_capture(cap.root, tmp_path / "data2", RedDetector(), scene_mode="mesh", scene_mesh=tmp_path / "other.ply")
    assert not (tmp_path / "data2").exists()
    shutil.rmtree(tmp_path / "data")


@pytest.mark.slow  # writes a dataset (a few seconds)
def test_record3d_r3d_file_is_imported(tmp_path):
    """A Record3D export (zip: metadata JSON with column-major K, rgbd/<i>.jpg, LZFSE float32 depth)
    made from the ray-cast capture imports like the folder it came from."""
    pytest.importorskip("lzfse")
    from tests.capture_fixtures import write_record3d

    cap = write_plain_capture(tmp_path / "cap", frames=1)
    report = import_capture(write_record3d(cap, tmp_path / "take.r3d"), tmp_path / "data", RedDetector())
    assert report.frames == ["frame_00001"]
    _check_dataset(tmp_path / "data", 1)
    assert not list(tmp_path.glob(".data*"))  # the unpacked frames are gone
    (tmp_path / "bad.r3d").write_bytes(b"not a zip")
    with pytest.raises(InputFileError, match="not a Record3D .r3d file"):
        import_capture(tmp_path / "bad.r3d", tmp_path / "data2", RedDetector())


def test_floor_is_the_lowest_level_even_below_a_bigger_bed():
    """RANSAC floor on points (camera frame, y down): a bed top 0.55 m above the floor holding
    three times its points, a wall; the floor is found at the camera's true height, 1.6 m."""
    from core.capture.room import cam2world_from_floor, find_floor

    rng = np.random.default_rng(1)
    up = np.array([0.0, -np.cos(0.3), -np.sin(0.3)])  # the camera pitched down by 0.3 rad
    e1 = np.cross(up, [1.0, 0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)

    def plane(height_below_camera, n, half):
        a, b = rng.uniform(-half, half, (2, n))
        c = np.array([0.0, 0.0, 3.0])
        c = c - (c @ up + height_below_camera) * up  # a point on the level
        return c + a[:, None] * e1 + b[:, None] * e2 + rng.normal(0, 0.005, (n, 1)) * up

    floor = plane(1.6, 3000, 2.0)
    bed = plane(1.6 - 0.55, 9000, 1.0)
    wall = np.c_[rng.uniform(-2, 2, 4000), rng.uniform(-1.5, 1.5, 4000), np.full(4000, 4.5)]
    f = find_floor(np.concatenate([floor, bed, wall]), rng=np.random.default_rng(0))
    assert f.offset == pytest.approx(1.6, abs=0.01)
    assert np.degrees(np.arccos(f.normal @ up)) < 1.0
    T = cam2world_from_floor(f)
    assert T[2, 3] == pytest.approx(1.6, abs=0.01)
    assert np.abs((np.c_[floor, np.ones(len(floor))] @ T.T)[:, 2]).max() < 0.05  # the floor points at z = 0


def _write_exr(path, channels: dict) -> None:
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, channels) as f:
        f.write(str(path))


def test_exr_depth_is_float_metres_and_bad_ones_are_named(tmp_path):
    pytest.importorskip("OpenEXR")
    from core.capture.layout import read_depth

    z = np.linspace(0.5, 4.0, 12 * 16, dtype=np.float32).reshape(12, 16)
    z[0, 0], z[0, 1], z[0, 2] = np.inf, np.nan, -1.0  # no readings
    _write_exr(tmp_path / "z.exr", {"Z": z})
    depth = read_depth(tmp_path / "z.exr", (16, 12), None)  # no depth_scale needed: metres
    assert depth.dtype == np.float32 and depth.shape == (12, 16)
    assert depth[0, :3].tolist() == [0, 0, 0] and np.array_equal(depth.ravel()[3:], z.ravel()[3:])
    # an RGB EXR: the first of R/G/B by name (R), with the other channels ignored
    _write_exr(tmp_path / "rgb.exr", {"R": z * 2, "G": z, "B": z})
    assert np.array_equal(read_depth(tmp_path / "rgb.exr", None, None).ravel()[3:], 2 * z.ravel()[3:])
    _write_exr(tmp_path / "two.exr", {"A": z, "B": z})
    with pytest.raises(InputFileError, match=r"two.exr: EXR depth has channels \['A', 'B'\]"):
        read_depth(tmp_path / "two.exr", None, None)
    with pytest.raises(InputFileError, match="z.exr: depth image is 16x12, expected 32x24"):
        read_depth(tmp_path / "z.exr", (32, 24), None)
    (tmp_path / "bad.exr").write_bytes(b"not an exr file")
    with pytest.raises(InputFileError, match="bad.exr: cannot read the EXR depth"):
        read_depth(tmp_path / "bad.exr", None, None)


@pytest.mark.slow  # writes a dataset (a few seconds)
def test_capture_with_exr_depth_imports_like_the_png_one(tmp_path):
    pytest.importorskip("OpenEXR")
    import cv2

    cap = write_plain_capture(tmp_path / "cap", frames=1)
    png = cap.root / "depth" / "0000.png"
    _write_exr(cap.root / "depth" / "0000.exr",
               {"Z": cv2.imread(str(png), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000})
    png.unlink()
    import_capture(cap.root, tmp_path / "data", RedDetector())
    _check_dataset(tmp_path / "data", 1)


def test_rational_lens_model_is_undone(tmp_path):
    """An 8-coefficient (rational, Azure Kinect's) colour camera: every pixel of the distortion-free
    target camera samples the source pixel that cv2.projectPoints gives for the same ray."""
    import cv2

    from core.capture.layout import read_intrinsics
    from core.capture.resample import make_resampler

    dist = [0.45, -2.6, 0.0008, -0.0004, 1.5, 0.33, -2.43, 1.42]  # k1 k2 p1 p2 k3 k4 k5 k6
    intr = {"color": {"fx": 610.0, "fy": 609.0, "cx": 639.2, "cy": 365.1, "width": 1280, "height": 720,
                      "distortion": dist}, "depth_scale": 0.001}
    (tmp_path / "intrinsics.json").write_text(json.dumps(intr))
    cam = read_intrinsics(tmp_path / "intrinsics.json").color
    assert cam.dist.tolist() == dist
    res = make_resampler(cam, (640, 360))
    K = res.dst.K
    uv = np.array([[320.0, 180.0], [40.0, 30.0], [600.0, 330.0], [100.0, 300.0]])
    rays = np.c_[(uv - K[:2, 2]) / [K[0, 0], K[1, 1]], np.ones(len(uv))]
    want, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), cam.K, np.asarray(dist))
    got = np.stack([res.map_x[uv[:, 1].astype(int), uv[:, 0].astype(int)],
                    res.map_y[uv[:, 1].astype(int), uv[:, 0].astype(int)]], 1)
    assert np.abs(got - want[:, 0]).max() < 0.05
    intr["color"]["distortion"] = dist[:6]
    (tmp_path / "intrinsics.json").write_text(json.dumps(intr))
    with pytest.raises(InputFileError, match=r"intrinsics.json: key 'color.distortion' must be 4, 5, 8, 12 or 14"):
        read_intrinsics(tmp_path / "intrinsics.json")


def test_the_documented_example_intrinsics_read():
    from pathlib import Path

    from core.capture.layout import read_intrinsics

    intr = read_intrinsics(Path(__file__).resolve().parent.parent / "docs" / "capture_intrinsics.example.json")
    assert intr.color.dist.size == 8 and intr.depth is not None and intr.depth.dist.size == 8
    assert (intr.color.width, intr.color.height, intr.depth.width, intr.depth.height) == (1280, 720, 640, 576)


def test_keypoint_pictures_draw_the_confident_keypoints_and_limbs():
    from core.capture.keypoint_preview import draw_body25, preview_name

    img = np.zeros((100, 200, 3), np.uint8)
    kp = np.zeros((25, 3))
    kp[1] = (50, 40, 1.0)    # neck
    kp[8] = (50, 90, 1.0)    # mid-hip: the limb 1-8 joins them
    kp[4] = (150, 50, 0.05)  # a wrist below the confidence floor
    out = draw_body25(img, kp)
    assert img.max() == 0  # drawn on a copy
    assert tuple(out[40, 50]) == (255, 220, 40)  # a confident joint: yellow
    assert out[65, 50].max() > 200  # on the limb between them
    assert out[50, 150].max() == 0 and out[10, 10].max() == 0  # not drawn / nothing there
    assert preview_name(0) == "keypoints_00001.jpg"


@pytest.mark.slow  # writes a dataset (a few seconds)
def test_import_writes_a_keypoint_picture_per_imported_frame(tmp_path):
    import cv2

    cap = write_plain_capture(tmp_path / "cap", frames=3, person_in=[True, False, True])
    report = import_capture(cap.root, tmp_path / "data", RedDetector())
    pics = sorted((tmp_path / "data" / "keypoints_preview" / "Capture_00001_01").iterdir())
    # numbered by the frame's place in the recording (its Blender frame), not by the source frame
    assert [p.name for p in pics] == ["keypoints_00001.jpg", "keypoints_00002.jpg"] and len(report.frames) == 2
    ds = ProxDataset(tmp_path / "data")
    f = ds.load_frame("Capture_00001_01", report.frames[1])
    pic = cv2.imread(str(pics[1]))[:, :, ::-1]
    assert pic.shape == f.color.shape
    x, y = (int(round(v)) for v in f.keypoints[1, :2])  # the neck, in the loaded (calibration) frame
    assert np.abs(pic[y, x].astype(int) - f.color[y, x].astype(int)).sum() > 100
    assert np.abs(pic[5, 5].astype(int) - f.color[5, 5].astype(int)).max() < 12  # elsewhere the frame itself
