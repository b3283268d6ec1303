"""Tiny hand-made PROX-layout datasets whose answers are known.

Everything is built in the *mirrored* frame the reader returns and written to disk flipped
(``cv2.flip(., 1)``), the way the Kinect files are stored. Sizes are the real ones where
the reader checks them (colour and colour masks 1920x1080, depth 512x424).

Known geometry (see ``Truth``):

* IR camera: intrinsics ``IR_K``, small distortion ``IR_DIST``, ``view_mtx`` = [R_ir | t_ir]
  (common Kinect frame -> IR camera);
* colour camera: ``COLOR_K``, ``COLOR_DIST``, pose R_c (Rodrigues ``COLOR_RVEC``), ``COLOR_T``
  (common -> colour camera), ``view_mtx`` = [R_c | T_c];
* depth: a plane at ``PLANE_DEPTH_M`` in front of the IR camera (z = const in the IR frame),
  with a block of missing (0) depth at the left edge and one marker pixel;
* body mask: a rectangle ``MASK_RECT`` (mirrored colour pixels) of value 0, with a band of
  value 254 (still body after PROX's threshold), background 255;
* colour image: a smooth gradient, R = column / 1919 * 255, G = row / 1079 * 255, B = 128.
"""
from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

COLOR_W, COLOR_H = 1920, 1080
DEPTH_W, DEPTH_H = 512, 424

IR_K = np.array([[365.0, 0.0, 257.0], [0.0, 366.0, 209.0], [0.0, 0.0, 1.0]])
IR_DIST = np.array([0.05, -0.10, 0.001, -0.0008, 0.02])
IR_RVEC = np.array([0.010, -0.020, 0.005])
IR_T = np.array([0.010, -0.002, 0.001])

COLOR_K = np.array([[1060.0, 0.0, 958.0], [0.0, 1058.0, 541.0], [0.0, 0.0, 1.0]])
COLOR_DIST = np.array([0.03, -0.05, 0.0005, 0.0004, 0.01])
COLOR_RVEC = np.array([0.020, 0.012, -0.010])
COLOR_T = np.array([-0.052, 0.001, 0.002])

PLANE_DEPTH_M = 2.0
PLANE_RAW = 16000  # uint16 png value: 16000 / 8 / 1000 = 2.0 m
ZERO_COLS = 40  # mirrored depth columns [0, 40) have no depth
MARKER_PIXEL = (10, 500)  # (row, column), mirrored depth image
MARKER_RAW = 12345  # -> 1.543125 m
MASK_RECT = (700, 300, 1300, 800)  # (u0, v0, u1, v1) mirrored colour pixels, body = [u0, u1) x [v0, v1)
MASK_254_ROWS = (500, 520)  # rows of the body drawn with 254 instead of 0

CAM2WORLD = np.array([
    [1.0, 0.0, 0.0, 0.5],
    [0.0, 0.0, 1.0, -2.0],
    [0.0, -1.0, 0.0, 1.2],
    [0.0, 0.0, 0.0, 1.0],
])
SDF_DIM = 4
SDF_MIN = [-1.0, -2.0, -0.5]
SDF_MAX = [2.0, 1.0, 2.5]

SCENE = "N3OpenArea"
REC_GOOD = "N3OpenArea_00157_01"
REC_BAD = "N3OpenArea_00157_02"
SCENE_NO_SDF = "BasementSittingBooth"
SCENE_BAD_SDF = "MPH1Library"


def frame_name(i: int) -> str:
    """PROX-style frame name, ``s001_frame_00001__00.00.00.029`` for i = 1."""
    ms = int(round(i * 33.3))
    return f"s001_frame_{i:05d}__00.00.{ms // 1000:02d}.{ms % 1000:03d}"


GOOD_FRAMES = [frame_name(i) for i in (1, 2, 3, 4)]  # single person, two people, nobody, empty mask
BAD_FRAMES = {  # frame -> what is broken (a good frame comes first)
    frame_name(1): "good",
    frame_name(2): "missing_depth",
    frame_name(3): "color_size",
    frame_name(4): "depth_size",
    frame_name(5): "mask_unreadable",
    frame_name(6): "keypoints_malformed",
    frame_name(7): "depth_8bit",
    frame_name(8): "keypoints_missing",
    frame_name(9): "mask_size",
    frame_name(10): "keypoints_wrong_length",
}


def rodrigues(rvec) -> np.ndarray:
    """(3,) Rodrigues vector -> (3, 3) rotation matrix."""
    return cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0]


def calibration_dicts() -> tuple[dict, dict]:
    """(Color.json, IR.json) contents with the known cameras."""
    r_c, r_ir = rodrigues(COLOR_RVEC), rodrigues(IR_RVEC)
    color = {
        "camera_mtx": COLOR_K.tolist(), "k": COLOR_DIST.tolist(),
        "view_mtx": np.hstack([r_c, COLOR_T[:, None]]).tolist(),
        "R": COLOR_RVEC.tolist(), "T": COLOR_T.tolist(),
        "f": [COLOR_K[0, 0], COLOR_K[1, 1]], "c": [COLOR_K[0, 2], COLOR_K[1, 2]],
    }
    ir = {
        "camera_mtx": IR_K.tolist(), "k": IR_DIST.tolist(),
        "view_mtx": np.hstack([r_ir, IR_T[:, None]]).tolist(),
        "R": IR_RVEC.tolist(), "T": IR_T.tolist(),
        "f": [IR_K[0, 0], IR_K[1, 1]], "c": [IR_K[0, 2], IR_K[1, 2]],
    }
    return color, ir


# -- images in the mirrored frame ------------------------------------------------------------
def color_image_mirrored() -> np.ndarray:
    """(1080, 1920, 3) uint8 RGB gradient, as the reader should return it."""
    u = np.linspace(0, 255, COLOR_W)[None, :].repeat(COLOR_H, 0)
    v = np.linspace(0, 255, COLOR_H)[:, None].repeat(COLOR_W, 1)
    return np.stack([u, v, np.full_like(u, 128)], axis=-1).round().astype(np.uint8)


def depth_raw_mirrored() -> np.ndarray:
    """(424, 512) uint16 depth png values, mirrored frame."""
    d = np.full((DEPTH_H, DEPTH_W), PLANE_RAW, dtype=np.uint16)
    d[:, :ZERO_COLS] = 0
    d[MARKER_PIXEL] = MARKER_RAW
    return d


def mask_png_mirrored(empty: bool = False) -> np.ndarray:
    """(1080, 1920) uint8 BodyIndexColor values, mirrored: body 0 (and 254), background 255."""
    m = np.full((COLOR_H, COLOR_W), 255, dtype=np.uint8)
    if not empty:
        u0, v0, u1, v1 = MASK_RECT
        m[v0:v1, u0:u1] = 0
        m[MASK_254_ROWS[0]:MASK_254_ROWS[1], u0:u1] = 254
    return m


def mask_bool_mirrored(empty: bool = False) -> np.ndarray:
    """The (1080, 1920) bool mask the reader should return."""
    return mask_png_mirrored(empty) <= 254


# -- keypoints ---------------------------------------------------------------------------------
def person(center_xy, conf: float, gender: str | None = None, hands: bool = True, spread: float = 60.0) -> dict:
    """An OpenPose person: 25 body points around ``center_xy`` (mirrored colour pixels)."""
    rng = np.random.default_rng(int(center_xy[0] * 7 + center_xy[1]))
    pts = np.asarray(center_xy, float) + rng.uniform(-spread, spread, size=(25, 2))
    pose = np.hstack([pts, np.full((25, 1), conf)])
    p = {"person_id": [-1], "pose_keypoints_2d": pose.ravel().tolist(),
         "face_keypoints_2d": np.tile([*center_xy, conf], 70).tolist()}
    if hands:
        p["hand_left_keypoints_2d"] = np.zeros(63).tolist()
        p["hand_right_keypoints_2d"] = np.tile([*center_xy, 0.5], 21).tolist()
    else:
        p["hand_left_keypoints_2d"] = []
        p["hand_right_keypoints_2d"] = []
    if gender:
        p["gender_gt"] = gender
    return p


def mask_center() -> tuple[float, float]:
    u0, v0, u1, v1 = MASK_RECT
    return ((u0 + u1) / 2.0, (v0 + v1) / 2.0)


OFF_MASK_XY = (200.0, 150.0)


def keypoints_doc(people: list[dict]) -> dict:
    return {"version": 1.3, "people": people}


# -- writing -----------------------------------------------------------------------------------
def write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def color_jpg_bytes(rgb_mirrored: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.flip(rgb_mirrored[:, :, ::-1], 1), [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return buf.tobytes()


@dataclass
class FrameFiles:
    """Encoded files shared by the frames (encoded once per session)."""

    color_jpg: bytes
    depth_png: bytes
    mask_png: bytes
    empty_mask_png: bytes


def encode_frame_files() -> FrameFiles:
    def png(img):
        ok, buf = cv2.imencode(".png", cv2.flip(img, 1))
        assert ok
        return buf.tobytes()

    return FrameFiles(color_jpg=color_jpg_bytes(color_image_mirrored()), depth_png=png(depth_raw_mirrored()),
                      mask_png=png(mask_png_mirrored()), empty_mask_png=png(mask_png_mirrored(empty=True)))


def write_frame(root: Path, rec: str, frame: str, files: FrameFiles, people: list[dict] | None,
                empty_mask: bool = False) -> None:
    """Colour, depth, colour mask and keypoints of one frame (``people=None``: no keypoint file)."""
    r = root / "recordings" / rec
    for sub, data in (("Color", files.color_jpg), ("Depth", files.depth_png),
                      ("BodyIndexColor", files.empty_mask_png if empty_mask else files.mask_png)):
        name = f"{frame}.jpg" if sub == "Color" else f"{frame}.png"
        (r / sub).mkdir(parents=True, exist_ok=True)
        (r / sub / name).write_bytes(data)
    if people is not None:
        write_json(root / "keypoints" / rec / f"{frame}_keypoints.json", keypoints_doc(people))


def write_scene(root: Path, name: str, sdf: str = "good") -> None:
    """A small box mesh in ``scenes/``, ``cam2world`` and (sdf = 'good' | 'bad' | 'none') an SDF."""
    import trimesh

    box = trimesh.creation.box(extents=(2.0, 3.0, 1.0))
    (root / "scenes").mkdir(parents=True, exist_ok=True)
    box.export(root / "scenes" / f"{name}.ply")
    write_json(root / "cam2world" / f"{name}.json", CAM2WORLD.tolist())
    if sdf == "none":
        return
    d = SDF_DIM
    x, y, z = np.meshgrid(np.arange(d), np.arange(d), np.arange(d), indexing="ij")
    values = (100 * x + 10 * y + z).astype(np.float32).ravel()  # C order: values[x, y, z]
    if sdf == "bad":
        values = values[:-1]
    (root / "sdf").mkdir(parents=True, exist_ok=True)
    np.save(root / "sdf" / f"{name}_sdf.npy", values)
    write_json(root / "sdf" / f"{name}.json", {"min": SDF_MIN, "max": SDF_MAX, "dim": d})


def write_base(root: Path) -> None:
    """Calibration, scenes, body segments: the dataset-wide files."""
    color, ir = calibration_dicts()
    write_json(root / "calibration" / "Color.json", color)
    write_json(root / "calibration" / "IR.json", ir)
    write_scene(root, SCENE, "good")
    write_scene(root, SCENE_NO_SDF, "none")
    write_scene(root, SCENE_BAD_SDF, "bad")
    write_json(root / "body_segments" / "L_Hand.json", {"verts_ind": [3, 1, 2]})
    write_json(root / "body_segments" / "back.json", {"verts_ind": [10, 11], "faces_ind": [0]})


def write_good_recording(root: Path, files: FrameFiles) -> None:
    c = mask_center()
    f1, f2, f3, f4 = GOOD_FRAMES
    write_frame(root, REC_GOOD, f1, files, [person(c, 0.9, gender="female")])
    # two people: the confident one is off the mask, the one to fit is on it
    write_frame(root, REC_GOOD, f2, files, [person(OFF_MASK_XY, 0.95, hands=False), person(c, 0.6, gender="male")])
    write_frame(root, REC_GOOD, f3, files, [])
    write_frame(root, REC_GOOD, f4, files, [person(c, 0.8)], empty_mask=True)
    gt = root / "ground_truth" / REC_GOOD
    gt.mkdir(parents=True, exist_ok=True)
    np.savez(gt / f"{f1}.npz", vertices=np.arange(12, dtype=np.float32).reshape(4, 3), betas=np.zeros(10))


def write_bad_recording(root: Path, files: FrameFiles) -> None:
    c = mask_center()
    rec = REC_BAD
    r = root / "recordings" / rec
    for frame, problem in BAD_FRAMES.items():
        write_frame(root, rec, frame, files, None if problem == "keypoints_missing" else [person(c, 0.9)])
        if problem == "missing_depth":
            (r / "Depth" / f"{frame}.png").unlink()
        elif problem == "color_size":
            assert cv2.imwrite(str(r / "Color" / f"{frame}.jpg"), np.zeros((480, 640, 3), np.uint8))
        elif problem == "depth_size":
            assert cv2.imwrite(str(r / "Depth" / f"{frame}.png"), np.zeros((240, 320), np.uint16))
        elif problem == "mask_unreadable":
            (r / "BodyIndexColor" / f"{frame}.png").write_bytes(b"not a png at all")
        elif problem == "keypoints_malformed":
            (root / "keypoints" / rec / f"{frame}_keypoints.json").write_text('{"people": [ {"pose_keypoints_2d": [1, 2,')
        elif problem == "depth_8bit":
            assert cv2.imwrite(str(r / "Depth" / f"{frame}.png"), np.zeros((DEPTH_H, DEPTH_W), np.uint8))
        elif problem == "mask_size":
            assert cv2.imwrite(str(r / "BodyIndexColor" / f"{frame}.png"), np.zeros((424, 512), np.uint8))
        elif problem == "keypoints_wrong_length":
            bad = person(c, 0.9)
            bad["pose_keypoints_2d"] = bad["pose_keypoints_2d"][:54]  # COCO-18, not BODY_25
            write_json(root / "keypoints" / rec / f"{frame}_keypoints.json", keypoints_doc([bad]))


def build_dataset(root: Path) -> Path:
    """The whole tiny dataset under ``root``; returns ``root``."""
    root = Path(root)
    files = encode_frame_files()
    write_base(root)
    write_good_recording(root, files)
    write_bad_recording(root, files)
    return root


def copy_dataset(src: Path, dst: Path) -> Path:
    """A private copy a test may break."""
    shutil.copytree(src, dst)
    return dst


# -- independent camera model (numpy, no OpenCV) ---------------------------------------------------
def distort(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """OpenCV's radial-tangential model on (N, 2) normalised coordinates."""
    k1, k2, p1, p2, k3 = dist
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=1)


def project(points_cam: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points -> (N, 2) pixels with distortion."""
    xy = points_cam[:, :2] / points_cam[:, 2:3]
    xyd = distort(xy, dist)
    return np.stack([K[0, 0] * xyd[:, 0] + K[0, 2], K[1, 1] * xyd[:, 1] + K[1, 2]], axis=1)


def undistort(uv: np.ndarray, K: np.ndarray, dist: np.ndarray, iterations: int = 200) -> np.ndarray:
    """(N, 2) pixels -> (N, 2) normalised coordinates, fixed-point iteration run to convergence."""
    target = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1]], axis=1)
    xy = target.copy()
    for _ in range(iterations):
        xy = xy + (target - distort(xy, dist))
    return xy


def color_cam_to_ir_cam(points_color: np.ndarray) -> np.ndarray:
    """Colour-camera frame -> IR-camera frame through the common frame, known poses."""
    r_c, r_ir = rodrigues(COLOR_RVEC), rodrigues(IR_RVEC)
    common = (points_color - COLOR_T) @ r_c  # R_c^T (p - T)
    return common @ r_ir.T + IR_T


def ir_cam_to_color_cam(points_ir: np.ndarray) -> np.ndarray:
    r_c, r_ir = rodrigues(COLOR_RVEC), rodrigues(IR_RVEC)
    common = (points_ir - IR_T) @ r_ir
    return common @ r_c.T + COLOR_T
