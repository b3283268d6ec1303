"""PROX-layout reader (core/data) on the hand-made datasets of ``prox_fixtures``."""
from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from core.data import (
    ProxDataset,
    depth_png_to_metres,
    depth_to_color_scan,
    iter_frames,
    load_calibration,
    read_openpose_json,
    select_frames,
    unproject_depth_to_common,
)
from core.data.depth import unproject_pixels_to_common
from core.errors import FZError, InputFileError, ParameterError
from tests import prox_fixtures as pf


@pytest.fixture(scope="session")
def prox_root(tmp_path_factory):
    """The tiny dataset, written once per test session (read-only for tests)."""
    return pf.build_dataset(tmp_path_factory.mktemp("prox") / "prox")


@pytest.fixture(scope="session")
def ds(prox_root):
    return ProxDataset(prox_root)


@pytest.fixture(scope="session")
def good_frame(ds):
    return ds.load_frame(pf.REC_GOOD, pf.GOOD_FRAMES[0])


def _minimal_root(tmp_path):
    """An (empty) dataset skeleton with the calibration only."""
    root = tmp_path / "mini"
    for sub in ("recordings", "keypoints", "cam2world"):
        (root / sub).mkdir(parents=True)
    color, ir = pf.calibration_dicts()
    pf.write_json(root / "calibration" / "Color.json", color)
    pf.write_json(root / "calibration" / "IR.json", ir)
    return root


# -- layout, recordings, frames ------------------------------------------------------------------
def test_root_validation_names_missing_folder(tmp_path):
    with pytest.raises(InputFileError) as e:
        ProxDataset(tmp_path / "nowhere")
    assert "nowhere" in e.value.path
    root = _minimal_root(tmp_path)
    shutil.rmtree(root / "recordings")
    with pytest.raises(InputFileError) as e:
        ProxDataset(root)
    assert e.value.path.endswith("recordings")


def test_recordings_scene_names_and_frames(ds):
    assert ds.recordings() == [pf.REC_GOOD, pf.REC_BAD]
    assert ds.scene_name("N3OpenArea_00157_01") == "N3OpenArea"
    assert ds.scene_name("MPH1Library_00034_01") == "MPH1Library"
    assert ds.scene_name("Vicon_03301_01") == "Vicon"
    assert ds.scene_name("My_Room_00001_02") == "My_Room"
    with pytest.raises(ParameterError):
        ds.scene_name("NoSubjectHere")
    assert ds.frames(pf.REC_GOOD) == pf.GOOD_FRAMES
    # union of Color/ and Depth/ stems: the frame without depth is listed (and fails on load)
    assert ds.frames(pf.REC_BAD) == sorted(pf.BAD_FRAMES)
    with pytest.raises(InputFileError) as e:
        ds.frames("N3OpenArea_99999_01")
    assert "N3OpenArea_99999_01" in e.value.path


def test_frame_selection_specs(ds):
    names = ds.frames(pf.REC_BAD)  # 10 frames
    assert ds.select(pf.REC_BAD, 0) == names[:1]
    assert ds.select(pf.REC_BAD, "0") == names[:1]
    assert ds.select(pf.REC_BAD, "3") == [names[3]]
    assert ds.select(pf.REC_BAD, "-1") == [names[-1]]
    assert ds.select(pf.REC_BAD, "0:100:3") == names[0:100:3]
    assert ds.select(pf.REC_BAD, "2:") == names[2:]
    assert ds.select(pf.REC_BAD, ":4") == names[:4]
    assert ds.select(pf.REC_BAD, "::2") == names[::2]
    assert ds.select(pf.REC_BAD, " 1 : 8 : 2 ") == names[1:8:2]
    assert ds.select(pf.REC_BAD, "::-1") == names[::-1]
    assert ds.select(pf.REC_BAD, None) == names
    assert ds.select(pf.REC_BAD, f"{names[4]}, {names[1]},{names[4]}") == [names[4], names[1]]
    assert ds.select(pf.REC_BAD, names[2]) == [names[2]]
    for bad in ("a:b", "1:2:3:4", "::0", "", "  ", "10", "-11", "50:60", f"{names[0]},s001_frame_99999__x"):
        with pytest.raises(ParameterError):
            ds.select(pf.REC_BAD, bad)
    with pytest.raises(ParameterError) as e:
        select_frames(names, "nope,alsonope")
    assert "nope" in str(e.value)


# -- calibration ------------------------------------------------------------------------------
def test_calibration_parsed(ds):
    calib = ds.calibration()
    np.testing.assert_allclose(calib.color_intrinsics.K, pf.COLOR_K)
    np.testing.assert_allclose(calib.ir_intrinsics.K, pf.IR_K)
    np.testing.assert_allclose(calib.ir_intrinsics.dist, pf.IR_DIST)
    assert (calib.color_intrinsics.width, calib.color_intrinsics.height) == (1920, 1080)
    assert (calib.ir_intrinsics.width, calib.ir_intrinsics.height) == (512, 424)
    np.testing.assert_allclose(calib.color_rvec, pf.COLOR_RVEC)
    np.testing.assert_allclose(calib.color_view[:, :3], pf.rodrigues(pf.COLOR_RVEC))
    assert calib.color["k"] == pf.COLOR_DIST.tolist()  # raw JSON kept


@pytest.mark.parametrize("which, key, value", [
    ("Color.json", "camera_mtx", [[1.0, 0.0], [0.0, 1.0]]),
    ("IR.json", "k", [0.1, 0.2, 0.3]),
    ("IR.json", "view_mtx", np.eye(3).tolist()),
    ("Color.json", "R", [0.1, 0.2]),
    ("Color.json", "T", "far away"),
    ("Color.json", "f", [1.0, 2.0, 3.0]),
])
def test_calibration_wrong_shapes(tmp_path, which, key, value):
    root = _minimal_root(tmp_path)
    path = root / "calibration" / which
    cam = json.loads(path.read_text())
    cam[key] = value
    path.write_text(json.dumps(cam))
    with pytest.raises(InputFileError) as e:
        load_calibration(root / "calibration")
    assert e.value.path == str(path) and key in e.value.problem


def test_calibration_missing_key_and_malformed(tmp_path):
    root = _minimal_root(tmp_path)
    path = root / "calibration" / "IR.json"
    cam = json.loads(path.read_text())
    del cam["view_mtx"]
    path.write_text(json.dumps(cam))
    with pytest.raises(InputFileError, match="view_mtx"):
        load_calibration(root / "calibration")
    path.write_text("{ not json")
    with pytest.raises(InputFileError, match="malformed JSON") as e:
        load_calibration(root / "calibration")
    assert e.value.path == str(path)
    (root / "calibration" / "Color.json").unlink()
    with pytest.raises(InputFileError, match="not found"):
        ProxDataset(root).calibration()


def test_calibration_accepts_rotation_matrix(tmp_path):
    root = _minimal_root(tmp_path)
    path = root / "calibration" / "Color.json"
    cam = json.loads(path.read_text())
    cam["R"] = pf.rodrigues(pf.COLOR_RVEC).tolist()
    path.write_text(json.dumps(cam))
    np.testing.assert_allclose(load_calibration(root / "calibration").color_rvec, pf.COLOR_RVEC, atol=1e-9)


# -- images: mirroring, depth scale, mask threshold -----------------------------------------------
def test_depth_scale():
    raw = np.array([[0, 8, 8000], [12345, 16000, 65535]], dtype=np.uint16)
    m = depth_png_to_metres(raw)
    assert m.dtype == np.float32
    np.testing.assert_allclose(m, [[0.0, 0.001, 1.0], [1.543125, 2.0, 8.191875]], rtol=1e-6)


def test_images_are_mirrored(ds, prox_root, good_frame):
    f = good_frame
    rec = prox_root / "recordings" / pf.REC_GOOD
    name = pf.GOOD_FRAMES[0]
    # colour: on disk R decreases with the column (stored unmirrored, BGR); loaded it increases
    raw_bgr = cv2.imread(str(rec / "Color" / f"{name}.jpg"))
    assert raw_bgr[540, 10, 2] > 240 and raw_bgr[540, -10, 2] < 15
    assert f.color.shape == (1080, 1920, 3) and f.color.dtype == np.uint8
    assert f.color[540, 10, 0] < 15 and f.color[540, -10, 0] > 240
    assert np.abs(f.color.astype(int) - pf.color_image_mirrored()).max() <= 6  # jpeg
    # depth: the missing-depth block is on the right on disk, on the left once loaded
    raw_d = cv2.imread(str(rec / "Depth" / f"{name}.png"), -1)
    assert (raw_d[:, -pf.ZERO_COLS:] == 0).all() and (raw_d[:, :pf.ZERO_COLS] > 0).all()
    assert f.depth_m.shape == (424, 512) and f.depth_m.dtype == np.float32
    assert (f.depth_m[:, :pf.ZERO_COLS] == 0).all() and (f.depth_m[:, pf.ZERO_COLS:] > 0).all()
    assert f.depth_m[pf.MARKER_PIXEL] == pytest.approx(pf.MARKER_RAW / 8000.0)
    assert f.depth_m[200, 300] == pytest.approx(pf.PLANE_DEPTH_M)
    # mask: asymmetric rectangle comes back where it was drawn in the mirrored frame; 254 is body
    assert f.mask.dtype == bool and f.mask.shape == (1080, 1920)
    np.testing.assert_array_equal(f.mask, pf.mask_bool_mirrored())
    assert f.mask[pf.MASK_254_ROWS[0], pf.MASK_RECT[0]]
    assert not np.array_equal(f.mask, f.mask[:, ::-1])


# -- the scan: IR -> common -> colour with distortion ------------------------------------------------
def test_scan_points_on_known_plane_and_pixels(good_frame):
    f = good_frame
    pts = f.scan_cam.astype(np.float64)
    assert pts.dtype == np.float64 and f.scan_cam.dtype == np.float32 and len(pts) > 10000
    # on the plane z_ir = 2 m, expressed in the colour frame
    r_c, r_ir = pf.rodrigues(pf.COLOR_RVEC), pf.rodrigues(pf.IR_RVEC)
    n_ir = np.array([0.0, 0.0, 1.0])  # plane n . p_ir = d
    n_color = r_c @ r_ir.T @ n_ir
    d_color = pf.PLANE_DEPTH_M + n_color @ (pf.COLOR_T - r_c @ r_ir.T @ pf.IR_T)
    np.testing.assert_allclose(pts @ n_color, d_color, atol=1e-5)
    assert (pts[:, 2] > 1.5).all()
    # back in the IR camera they sit on integer depth pixels (undistortion inverts distortion)
    ir = pf.color_cam_to_ir_cam(pts)
    uv_ir = pf.project(ir, pf.IR_K, pf.IR_DIST)
    assert np.abs(uv_ir - np.round(uv_ir)).max() < 1e-3
    assert (np.round(uv_ir[:, 0]) >= pf.ZERO_COLS).all()  # zero-depth pixels dropped
    # projected into the colour image (numpy model) they fall on the body rectangle
    uv_c = pf.project(pts, pf.COLOR_K, pf.COLOR_DIST)
    u0, v0, u1, v1 = pf.MASK_RECT
    assert (uv_c[:, 0] > u0 - 0.5 - 1e-3).all() and (uv_c[:, 0] < u1 - 0.5 + 1e-3).all()
    assert (uv_c[:, 1] > v0 - 0.5 - 1e-3).all() and (uv_c[:, 1] < v1 - 0.5 + 1e-3).all()
    # colours are the colour image at those pixels (R follows the column, G the row)
    np.testing.assert_allclose(f.scan_colors[:, 0], uv_c[:, 0] / 1919.0, atol=0.03)
    np.testing.assert_allclose(f.scan_colors[:, 1], uv_c[:, 1] / 1079.0, atol=0.03)


@pytest.mark.slow
def test_scan_covers_expected_depth_pixels(good_frame):
    """Independent forward model: every depth pixel whose exact colour projection is clearly
    on the mask is in the scan, and no pixel clearly off it is."""
    v, u = np.divmod(np.arange(424 * 512), 512)
    d = pf.depth_raw_mirrored().ravel() / 8000.0
    xy = pf.undistort(np.stack([u, v], 1).astype(float), pf.IR_K, pf.IR_DIST)
    ir = np.hstack([xy * d[:, None], d[:, None]])
    col = pf.ir_cam_to_color_cam(ir)
    uv = pf.project(col, pf.COLOR_K, pf.COLOR_DIST)
    u0, v0, u1, v1 = pf.MASK_RECT
    margin = 0.05  # pixels, away from the rounding boundary

    def inside(m):
        return ((uv[:, 0] > u0 - 0.5 + m) & (uv[:, 0] < u1 - 0.5 - m) & (uv[:, 1] > v0 - 0.5 + m)
                & (uv[:, 1] < v1 - 0.5 - m) & (d > 0))

    sure_in, maybe_in = inside(margin), inside(-margin)
    got = pf.color_cam_to_ir_cam(good_frame.scan_cam.astype(np.float64))
    uv_ir = np.round(pf.project(got, pf.IR_K, pf.IR_DIST)).astype(int)
    got_idx = set((uv_ir[:, 1] * 512 + uv_ir[:, 0]).tolist())
    assert len(got_idx) == len(got)  # one point per depth pixel
    assert set(np.flatnonzero(sure_in).tolist()) <= got_idx <= set(np.flatnonzero(maybe_in).tolist())


def test_unproject_matches_independent_model(ds):
    calib = ds.calibration()
    depth = pf.depth_raw_mirrored() / 8000.0
    common = unproject_depth_to_common(depth, calib)
    assert common.shape == (424, 512, 3)
    v, u = 100, 300
    xy = pf.undistort(np.array([[u, v]], float), pf.IR_K, pf.IR_DIST)[0]
    p_ir = np.array([xy[0] * 2.0, xy[1] * 2.0, 2.0])
    expected_common = (p_ir - pf.IR_T) @ pf.rodrigues(pf.IR_RVEC)
    np.testing.assert_allclose(common[v, u], expected_common, atol=1e-5)
    np.testing.assert_array_equal(unproject_depth_to_common(depth, calib.ir), common)
    # the per-camera ray table gives the same points as undistorting the pixels themselves
    rng = np.random.default_rng(0)
    v, u = rng.integers(0, 424, 500), rng.integers(0, 512, 500)
    d = rng.uniform(0.5, 4.0, 500)
    np.testing.assert_array_equal(unproject_pixels_to_common(u, v, d, calib.ir, image_shape=(424, 512)),
                                  unproject_pixels_to_common(u, v, d, calib.ir))


def test_scan_world_and_without_color(ds, good_frame):
    f = good_frame
    c2w = pf.CAM2WORLD
    np.testing.assert_allclose(f.scan_world, f.scan_cam @ c2w[:3, :3].T + c2w[:3, 3], atol=1e-5)
    np.testing.assert_allclose(f.cam2world, c2w)
    assert f.scan_colors.dtype == np.float32 and f.scan_world.dtype == np.float32
    g = ds.load_frame(pf.REC_GOOD, pf.GOOD_FRAMES[0], with_color=False)
    assert g.color is None
    np.testing.assert_array_equal(g.scan_cam, f.scan_cam)
    np.testing.assert_allclose(g.scan_colors, np.tile([1.0, 0.75, 0.8], (len(g.scan_cam), 1)))


def test_depth_to_color_scan_direct(ds):
    calib = ds.calibration()
    depth = np.zeros((424, 512), np.float32)
    pts, cols = depth_to_color_scan(depth, pf.mask_bool_mirrored(), calib)  # no depth at all
    assert pts.shape == (0, 3) and cols.shape == (0, 3)
    with pytest.raises(ParameterError):
        depth_to_color_scan(depth, np.ones((424, 512), bool), calib)
    # a wall 5 mm in front of the colour camera is dropped by the z > 0.01 m test
    near = np.full((424, 512), 0.005, np.float32)
    assert len(depth_to_color_scan(near, np.ones((1080, 1920), bool), calib)[0]) == 0


# -- frames: keypoints, flags ----------------------------------------------------------------------
def test_frame_fields(good_frame):
    f = good_frame
    assert (f.recording, f.name, f.index, f.scene) == (pf.REC_GOOD, pf.GOOD_FRAMES[0], 0, pf.SCENE)
    assert f.keypoints.shape == (25, 3) and f.keypoints.dtype == np.float32
    assert f.face.shape == (70, 3) and f.hand_left.shape == (21, 3) and f.hand_right.shape == (21, 3)
    assert f.gender == "female" and f.flags == []


def test_several_people_pick_the_one_on_the_mask(ds):
    f = ds.load_frame(pf.REC_GOOD, pf.GOOD_FRAMES[1])
    assert "multiple_people" in f.flags and f.gender == "male"
    np.testing.assert_allclose(f.keypoints[:, 2], 0.6)  # not the more confident off-mask person
    assert f.mask[np.round(f.keypoints[:, 1]).astype(int), np.round(f.keypoints[:, 0]).astype(int)].mean() > 0.9


def test_keypoint_tie_break_and_no_mask(tmp_path):
    path = tmp_path / "k.json"
    c = pf.mask_center()
    pf.write_json(path, pf.keypoints_doc([pf.person(c, 0.5), pf.person(c, 0.7), pf.person(pf.OFF_MASK_XY, 0.9)]))
    on_mask = read_openpose_json(path, pf.mask_bool_mirrored())
    assert on_mask["person_index"] == 1 and on_mask["num_people"] == 3  # tie on the mask: more confident
    assert read_openpose_json(path)["person_index"] == 2  # no mask: most confident
    # low-confidence points do not count on the mask
    weak = pf.person(c, 0.05)
    pf.write_json(path, pf.keypoints_doc([weak, pf.person(pf.OFF_MASK_XY, 0.2)]))
    assert read_openpose_json(path, pf.mask_bool_mirrored())["person_index"] == 1


def test_a_hidden_person_whose_keypoints_miss_the_mask_beats_a_confident_one_off_it(tmp_path):
    """Behind furniture only the hands and the top of the head show: the mask holds small bits
    beside the wrists and above the eyes, and none of the person's keypoints lands on it."""
    hidden = np.zeros((25, 3), np.float32)
    hidden[:, :2] = [960.0, 500.0] + np.random.default_rng(0).uniform(-80, 80, (25, 2))
    hidden[:, 2] = 0.3
    names = {n: i for i, n in enumerate(("nose", "neck", "r_sh", "r_el", "r_wr", "l_sh", "l_el", "l_wr"))}
    hidden[names["nose"], :2] = [960, 420]
    hidden[names["r_wr"], :2] = [880, 470]
    hidden[names["l_wr"], :2] = [1040, 470]
    mask = np.zeros((1080, 1920), bool)
    mask[380:400, 945:975] = True        # the top of the head, 20-40 px above the nose
    mask[475:490, 860:875] = True        # the hands, just past the wrists
    mask[475:490, 1045:1060] = True
    assert not mask[np.round(hidden[:, 1]).astype(int), np.round(hidden[:, 0]).astype(int)].any()
    poster = hidden.copy()
    poster[:, 0] += 600
    poster[:, 2] = 0.9
    path = tmp_path / "k.json"
    doc = [{"pose_keypoints_2d": p.ravel().tolist()} for p in (poster, hidden)]
    pf.write_json(path, pf.keypoints_doc(doc))
    assert read_openpose_json(path, mask)["person_index"] == 1
    assert read_openpose_json(path)["person_index"] == 0   # without a mask: the most confident


def test_people_the_mask_cannot_tell_apart_are_kept_for_the_fit(tmp_path):
    path = tmp_path / "k.json"
    c = pf.mask_center()
    hidden, poster = pf.person(c, 0.3), pf.person(pf.OFF_MASK_XY, 0.9)
    pf.write_json(path, pf.keypoints_doc([hidden, poster]))
    empty = np.zeros((1080, 1920), bool)
    got = read_openpose_json(path, empty)
    assert got["person_index"] == 1 and "ambiguous_person" in got["flags"]
    assert len(got["others"]) == 1
    np.testing.assert_array_equal(got["others"][0].ravel(), np.asarray(hidden["pose_keypoints_2d"], np.float32))
    # the mask tells them apart: nobody else is kept
    told = read_openpose_json(path, pf.mask_bool_mirrored())
    assert told["person_index"] == 0 and told["others"] == [] and "ambiguous_person" not in told["flags"]
    assert "multiple_people" in told["flags"]


def test_zero_people_and_empty_mask(ds):
    f = ds.load_frame(pf.REC_GOOD, pf.GOOD_FRAMES[2])
    assert f.keypoints is None and f.hand_left is None and f.face is None and f.gender is None
    assert "no_keypoints" in f.flags and len(f.scan_cam) > 0
    e = ds.load_frame(pf.REC_GOOD, pf.GOOD_FRAMES[3])
    assert "empty_mask" in e.flags and not e.mask.any()
    assert e.scan_cam.shape == (0, 3) and e.scan_world.shape == (0, 3) and e.scan_colors.shape == (0, 3)
    assert e.keypoints is not None


def test_keypoint_file_errors(tmp_path):
    path = tmp_path / "k.json"
    with pytest.raises(InputFileError, match="not found"):
        read_openpose_json(path)
    path.write_text("[1, 2")
    with pytest.raises(InputFileError, match="malformed JSON"):
        read_openpose_json(path)
    path.write_text(json.dumps({"version": 1.3}))
    with pytest.raises(InputFileError, match="people"):
        read_openpose_json(path)
    p = pf.person(pf.mask_center(), 0.9)
    p["face_keypoints_2d"] = [1.0] * 30
    pf.write_json(path, pf.keypoints_doc([p]))
    with pytest.raises(InputFileError, match="face_keypoints_2d") as e:
        read_openpose_json(path)
    assert e.value.path == str(path)
    p = pf.person(pf.mask_center(), 0.9, hands=False)
    pf.write_json(path, pf.keypoints_doc([p]))
    got = read_openpose_json(path)
    assert got["hand_left"] is None and got["hand_right"] is None and got["pose"].shape == (25, 3)


# -- bad frames in a batch ---------------------------------------------------------------------------
EXPECTED_BAD = {  # problem -> (sub-path the error names, words of the message)
    "missing_depth": ("Depth", "not found"),
    "color_size": ("Color", "640x480"),
    "depth_size": ("Depth", "320x240"),
    "mask_unreadable": ("BodyIndexColor", "cannot decode"),
    "keypoints_malformed": ("keypoints", "malformed JSON"),
    "depth_8bit": ("Depth", "16-bit"),
    "keypoints_missing": ("keypoints", "not found"),
    "mask_size": ("BodyIndexColor", "512x424"),
    "keypoints_wrong_length": ("keypoints", "expected 75"),
}


def test_iter_frames_skips_and_reports_bad_frames(ds):
    errors = {}
    loaded = [name for name, frame in iter_frames(ds, pf.REC_BAD, ":", lambda n, e: errors.setdefault(n, e))]
    problems = pf.BAD_FRAMES
    assert loaded == [n for n, p in problems.items() if p == "good"]
    assert set(errors) == {n for n, p in problems.items() if p != "good"}
    for name, exc in errors.items():
        where, words = EXPECTED_BAD[problems[name]]
        assert isinstance(exc, InputFileError)
        assert where in exc.path and name in exc.path, (problems[name], exc.path)
        assert words in str(exc), (problems[name], str(exc))


def test_iter_frames_without_handler_raises(ds):
    with pytest.raises(InputFileError):
        list(iter_frames(ds, pf.REC_BAD, "0:2", None))
    with pytest.raises(ParameterError):  # a bad spec is not a per-frame error
        list(iter_frames(ds, pf.REC_BAD, "1:x", lambda n, e: None))


def test_load_unknown_frame(ds):
    with pytest.raises(InputFileError, match="frame not found"):
        ds.load_frame(pf.REC_GOOD, "s001_frame_99999__00.00.00.000")


def test_missing_cam2world_names_file(tmp_path, prox_root):
    root = pf.copy_dataset(prox_root, tmp_path / "copy")
    (root / "cam2world" / f"{pf.SCENE}.json").unlink()
    with pytest.raises(FZError) as e:
        ProxDataset(root).load_frame(pf.REC_GOOD, pf.GOOD_FRAMES[0])
    assert e.value.path.endswith(f"{pf.SCENE}.json")


# -- scenes, SDF, segments, ground truth --------------------------------------------------------------
def test_load_scene_with_sdf(ds):
    s = ds.load_scene(pf.SCENE)
    assert s.vertices.dtype == np.float32 and s.vertices.shape == (8, 3)
    assert s.faces.dtype == np.int64 and s.faces.shape == (12, 3)
    np.testing.assert_allclose(s.cam2world, pf.CAM2WORLD)
    assert s.mesh().vertices.shape == (8, 3)
    np.testing.assert_allclose(np.abs(s.vertices).max(axis=0), [1.0, 1.5, 0.5])
    sdf = s.sdf
    assert sdf.dim == pf.SDF_DIM and sdf.values.shape == (4, 4, 4) and sdf.values.dtype == np.float32
    assert sdf.values[1, 2, 3] == 123.0 and sdf.values[3, 0, 1] == 301.0  # indexed [x, y, z]
    np.testing.assert_allclose(sdf.grid_min, pf.SDF_MIN)
    np.testing.assert_allclose(sdf.grid_max, pf.SDF_MAX)
    np.testing.assert_allclose(sdf.voxel_size, [1.0, 1.0, 1.0])


def test_scene_without_sdf_and_bad_scenes(ds):
    assert ds.load_scene(pf.SCENE_NO_SDF).sdf is None
    with pytest.raises(InputFileError, match="dim") as e:
        ds.load_scene(pf.SCENE_BAD_SDF)
    assert e.value.path.endswith(f"{pf.SCENE_BAD_SDF}_sdf.npy")
    with pytest.raises(InputFileError) as e:
        ds.load_scene("NoSuchScene")
    assert e.value.path.endswith("NoSuchScene.ply")


def test_body_segments_and_ground_truth(ds, tmp_path):
    seg = ds.body_segments()
    assert sorted(seg) == ["L_Hand", "back"]
    np.testing.assert_array_equal(seg["L_Hand"], [3, 1, 2])
    assert seg["back"].dtype == np.int64
    assert ProxDataset(_minimal_root(tmp_path)).body_segments() == {}
    gt = ds.ground_truth(pf.REC_GOOD, pf.GOOD_FRAMES[0])
    assert set(gt) == {"vertices", "betas"} and gt["vertices"].shape == (4, 3)
    assert ds.ground_truth(pf.REC_GOOD, pf.GOOD_FRAMES[1]) is None
