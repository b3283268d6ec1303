"""Reader for a dataset in PROX's folder layout (the qualitative and quantitative sets, and
the synthetic sets ``fz synth`` writes).

::

    <root>/recordings/<Scene>_<SubjectID>_<Seq>/{Color/*.jpg, Depth/*.png, BodyIndexColor/*.png, ...}
    <root>/keypoints/<rec>/<frame>_keypoints.json
    <root>/calibration/{Color,IR}.json
    <root>/cam2world/<scene>.json          4x4, colour camera -> world
    <root>/scenes/<scene>.ply              world frame
    <root>/sdf/<scene>_sdf.npy + <scene>.json   (optional)
    <root>/body_segments/*.json            (optional)
    <root>/ground_truth/<rec>/<frame>.npz  (optional, synthetic benchmark)

Images and masks are mirrored on load (``cv2.flip(., 1)``) exactly like PROX does;
keypoints and calibration are already in that mirrored frame.
"""
from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputFileError, ParameterError
from .calibration import check_rotation, load_calibration, read_json
from .depth import depth_png_to_metres, depth_to_color_scan
from .frames import select_frames
from .keypoints import read_openpose_json
from .types import COLOR_SIZE, DEPTH_SIZE, Calibration, Frame, Scene, SDFGrid

REQUIRED_FOLDERS = ("recordings", "calibration", "keypoints", "cam2world")
MASK_THRESHOLD = 254  # PROX: cv2.threshold(mask, 254, 255, THRESH_BINARY); body where 0
_SCENE_RE = re.compile(r"^(.+?)_\d")


# -- image files ---------------------------------------------------------------------------
MAX_IMAGE_BYTES = 64 * 1024 * 1024  # a PROX colour jpg is ~0.3 MB, a depth or mask png well under 1 MB
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # colour type -> channels (3: palette, decoded to 3)


def image_header(data: bytes, path: Path) -> tuple[int, int, int, int]:
    """(width, height, bits per sample, channels) from a PNG's IHDR or a JPEG's SOF marker,
    read from the encoded bytes without decoding any pixel. ``InputFileError`` naming the file
    when it is neither a PNG nor a JPEG, or its header is broken."""
    if data[:8] == _PNG_SIGNATURE:
        if len(data) < 26 or data[12:16] != b"IHDR":
            raise InputFileError(path, "broken PNG header")
        width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        return width, height, data[24], _PNG_CHANNELS.get(data[25], 0)
    if data[:2] == b"\xff\xd8":
        i = 2
        while i + 4 <= len(data):
            if data[i] != 0xFF:
                raise InputFileError(path, "broken JPEG header")
            marker = data[i + 1]
            if marker == 0xFF:  # fill byte
                i += 1
                continue
            if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
                i += 2
                continue
            length = int.from_bytes(data[i + 2:i + 4], "big")
            if marker in _JPEG_SOF:
                if i + 10 > len(data):
                    break
                bits = data[i + 4]
                height, width = int.from_bytes(data[i + 5:i + 7], "big"), int.from_bytes(data[i + 7:i + 9], "big")
                return width, height, bits, data[i + 9]
            if marker in (0xD9, 0xDA) or length < 2:  # end of image / start of scan before any frame header
                break
            i += 2 + length
        raise InputFileError(path, "broken JPEG header (no frame size found)")
    raise InputFileError(path, "cannot decode the image (not a PNG or JPEG file)")


def _imread(path: Path, flags: int, size: tuple[int, int] | None = None, what: str = "image",
            sample: tuple[int, int] | None = None) -> np.ndarray:
    """``cv2.imread`` that also works with non-ASCII paths; errors name the file. With ``size``
    ((width, height)) and ``sample`` ((bits per sample, channels)), the image's header is checked
    first, so a file of the wrong size or type is refused before a single pixel is decoded."""
    if not path.is_file():
        raise InputFileError(path, "file not found")
    try:
        nbytes = path.stat().st_size
        if nbytes > MAX_IMAGE_BYTES:
            raise InputFileError(path, f"{nbytes} bytes, too large for a {what}")
        data = np.fromfile(str(path), dtype=np.uint8)
    except OSError as e:
        raise InputFileError(path, f"cannot read ({e})") from e
    if data.size == 0:
        raise InputFileError(path, "cannot decode the image (empty file)")
    width, height, bits, channels = image_header(data[:1 << 20].tobytes(), path)
    if size is not None and (width, height) != tuple(size):
        raise InputFileError(path, f"{what} is {width}x{height}, expected {size[0]}x{size[1]}")
    if sample is not None and (bits, channels) != tuple(sample):
        raise InputFileError(path, f"{what} must be {sample[1]}-channel {sample[0]}-bit, "
                                   f"got {channels} channel(s) of {bits}-bit samples")
    image = cv2.imdecode(data, flags)
    if image is None:
        raise InputFileError(path, "cannot decode the image (unreadable or not an image)")
    return image


def _check_size(path: Path, image: np.ndarray, size: tuple[int, int], what: str) -> None:
    width, height = size
    if image.shape[:2] != (height, width):
        raise InputFileError(path, f"{what} is {image.shape[1]}x{image.shape[0]}, expected {width}x{height}")


def read_color_image(path) -> np.ndarray:
    """A colour jpg -> (1080, 1920, 3) uint8 RGB, mirrored."""
    path = Path(path)
    bgr = _imread(path, cv2.IMREAD_COLOR, COLOR_SIZE, "colour image")
    _check_size(path, bgr, COLOR_SIZE, "colour image")
    return np.ascontiguousarray(cv2.flip(bgr, 1)[:, :, ::-1])


def read_depth_image(path) -> np.ndarray:
    """A Kinect depth png (uint16, value / 8 / 1000 = metres) -> (424, 512) float32 metres,
    mirrored; 0 where there is no depth."""
    path = Path(path)
    raw = _imread(path, cv2.IMREAD_UNCHANGED, DEPTH_SIZE, "depth image", sample=(16, 1))
    if raw.ndim != 2 or raw.dtype != np.uint16:
        chans = 1 if raw.ndim == 2 else raw.shape[2]
        raise InputFileError(path, f"depth image must be single-channel 16-bit, got {chans} channel(s) of {raw.dtype}")
    _check_size(path, raw, DEPTH_SIZE, "depth image")
    return cv2.flip(depth_png_to_metres(raw), 1)


def read_body_mask(path) -> np.ndarray:
    """A ``BodyIndexColor`` png -> (1080, 1920) bool, True on the body, mirrored.

    PROX: grayscale, ``cv2.threshold(., 254, 255, THRESH_BINARY)``, body where the result is 0.
    """
    path = Path(path)
    gray = _imread(path, cv2.IMREAD_GRAYSCALE, COLOR_SIZE, "body mask")
    _check_size(path, gray, COLOR_SIZE, "body mask")
    binary = cv2.threshold(gray, MASK_THRESHOLD, 255, cv2.THRESH_BINARY)[1]
    return cv2.flip(binary, 1) == 0


def _float_array(value, shape: tuple[int, ...], path: Path, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputFileError(path, f"{what} is not a numeric array") from None
    if arr.shape != shape:
        raise InputFileError(path, f"{what} has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise InputFileError(path, f"{what} has non-finite values")
    return arr


# -- the dataset -------------------------------------------------------------------------------
def read_mesh_file(path) -> tuple[np.ndarray, np.ndarray]:
    """A triangle mesh file (``.ply``: a scene or a fitted body, world frame) -> ((V, 3) float32 vertices, (F, 3) int64 faces)."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "file not found")
    try:
        mesh = trimesh.load(str(path), process=False, force="mesh")
    except Exception as e:  # trimesh raises many kinds on a broken file
        raise InputFileError(path, f"cannot read the mesh ({e})") from e
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float32).reshape(-1, 3)
    if len(faces) == 0 or len(vertices) == 0:
        raise InputFileError(path, "the scene mesh has no triangles")
    bad = int(np.count_nonzero(~np.isfinite(vertices).all(axis=1)))
    if bad:
        raise InputFileError(path, f"{bad} of the mesh's {len(vertices)} vertices have non-finite coordinates")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputFileError(path, f"faces index vertices outside 0..{len(vertices) - 1}")
    return vertices, faces


def read_cam2world(path) -> np.ndarray:
    """(4, 4) float64 from a cam2world json: colour-camera frame -> world frame."""
    path = Path(path)
    mat = _float_array(read_json(path), (4, 4), path, "cam2world")
    if not np.allclose(mat[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise InputFileError(path, f"cam2world's last row is {mat[3].tolist()}, expected [0, 0, 0, 1]")
    check_rotation(mat[:3, :3], path, "cam2world's 3x3 part")
    return mat


def load_scene_file(ply_path, cam2world_path=None) -> Scene:
    """A scene ``.ply`` outside a dataset, with its cam2world json if given (else None)."""
    vertices, faces = read_mesh_file(ply_path)
    cam2world = read_cam2world(cam2world_path) if cam2world_path is not None else None
    return Scene(name=Path(ply_path).stem, vertices=vertices, faces=faces, cam2world=cam2world, sdf=None, path=Path(ply_path))


class ProxDataset:
    """A PROX-layout dataset rooted at ``root``; validates the required folders
    (``recordings/``, ``calibration/``, ``keypoints/``, ``cam2world/``) on construction."""

    def __init__(self, root):
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputFileError(self.root, "dataset folder not found")
        for name in REQUIRED_FOLDERS:
            if not (self.root / name).is_dir():
                raise InputFileError(self.root / name, "missing folder (a PROX dataset needs "
                                     + ", ".join(f"{n}/" for n in REQUIRED_FOLDERS) + ")")
        self._calibration: Calibration | None = None
        self._cam2world: dict[str, np.ndarray] = {}
        self._frames: dict[str, list[str]] = {}

    def __repr__(self) -> str:
        return f"ProxDataset({str(self.root)!r})"

    # -- recordings and frames -------------------------------------------------------------
    def recordings(self) -> list[str]:
        """Sorted names of the folders in ``recordings/``."""
        return sorted(p.name for p in (self.root / "recordings").iterdir()
                      if p.is_dir() and not p.name.startswith("."))

    def recording_dir(self, recording: str) -> Path:
        """``recordings/<recording>``; ``InputFileError`` when it does not exist."""
        path = self.root / "recordings" / recording
        if not recording or Path(recording).name != recording or not path.is_dir():
            raise InputFileError(path, "recording not found")
        return path

    @staticmethod
    def scene_name(recording: str) -> str:
        """Scene of a recording named ``<Scene>_<SubjectID>_<Seq>``: everything before the
        first ``_`` followed by a digit (``N3OpenArea_00157_01`` -> ``N3OpenArea``)."""
        m = _SCENE_RE.match(recording)
        if not m:
            raise ParameterError(f"recording name '{recording}' is not of the form <Scene>_<SubjectID>_<Seq>")
        return m.group(1)

    def frames(self, recording: str) -> list[str]:
        """Sorted frame names of a recording: the stems of ``Color/*.jpg`` and ``Depth/*.png``
        (their union, so a frame missing one of them shows up and fails when loaded)."""
        if recording not in self._frames:
            rec = self.recording_dir(recording)
            color, depth = rec / "Color", rec / "Depth"
            if not color.is_dir() and not depth.is_dir():
                raise InputFileError(color, "missing folder (a recording needs Color/ or Depth/)")
            stems = {p.stem for p in color.glob("*.jpg")} | {p.stem for p in depth.glob("*.png")}
            self._frames[recording] = sorted(s for s in stems if not s.startswith("."))
        return list(self._frames[recording])

    def select(self, recording: str, spec) -> list[str]:
        """Frame names chosen by ``spec``: a frame's name (always read as a name when a frame
        has it), ``#N`` / ``#start:stop:step`` (indices into the sorted list), ``start:stop:step``
        or a plain integer (indices, when no frame is named so), or comma-separated items of
        these (see ``frames.select_frames``). ``ParameterError`` on a bad spec or unknown name."""
        names = self.frames(recording)
        if not names:
            raise InputFileError(self.recording_dir(recording) / "Color", "the recording has no frames")
        return select_frames(names, spec)

    # -- per-frame files ---------------------------------------------------------------------
    def color_path(self, recording: str, frame: str) -> Path:
        return self.root / "recordings" / recording / "Color" / f"{frame}.jpg"

    def depth_path(self, recording: str, frame: str) -> Path:
        return self.root / "recordings" / recording / "Depth" / f"{frame}.png"

    def mask_path(self, recording: str, frame: str) -> Path:
        return self.root / "recordings" / recording / "BodyIndexColor" / f"{frame}.png"

    def keypoints_path(self, recording: str, frame: str) -> Path:
        return self.root / "keypoints" / recording / f"{frame}_keypoints.json"

    def load_frame(self, recording: str, frame_name: str, with_color: bool = True) -> Frame:
        """Load one frame: depth, body mask, colour (unless ``with_color=False``; then
        ``color`` is None and the scan gets PROX's default colour), keypoints and the body
        scan in the colour-camera and world frames.

        An empty mask is not an error: the frame gets the flag ``empty_mask`` and an empty
        scan; a mask that covers the whole image gets the warning flag ``full_mask``. Missing/unreadable/wrong-sized files raise ``InputFileError`` naming the file.
        """
        names = self.frames(recording)
        if frame_name not in names:
            raise InputFileError(self.depth_path(recording, frame_name), "frame not found in the recording")
        scene = self.scene_name(recording)
        calib = self.calibration()
        cam2world = self.cam2world(scene)
        depth = read_depth_image(self.depth_path(recording, frame_name))
        mask = read_body_mask(self.mask_path(recording, frame_name))
        color = read_color_image(self.color_path(recording, frame_name)) if with_color else None
        kp = read_openpose_json(self.keypoints_path(recording, frame_name), mask=mask)
        flags = list(kp["flags"])
        if not mask.any():
            flags.append("empty_mask")
        elif mask.all():
            flags.append("full_mask")  # every pixel is "body": the mask is most likely inverted or blank
        scan_cam, scan_colors = depth_to_color_scan(depth, mask, calib, color)
        if mask.any() and len(scan_cam) == 0:
            flags.append("empty_scan")
        scan_world = (scan_cam.astype(np.float64) @ cam2world[:3, :3].T + cam2world[:3, 3]).astype(np.float32)
        return Frame(recording=recording, name=frame_name, index=names.index(frame_name), color=color,
                     depth_m=depth, mask=mask, keypoints=kp["pose"], hand_left=kp["hand_left"],
                     hand_right=kp["hand_right"], face=kp["face"], gender=kp["gender"],
                     scan_cam=scan_cam, scan_colors=scan_colors, scan_world=scan_world, flags=flags,
                     scene=scene, cam2world=cam2world, other_poses=kp["others"])

    # -- dataset-wide files ----------------------------------------------------------------
    def calibration(self) -> Calibration:
        """``calibration/Color.json`` and ``calibration/IR.json`` (read once)."""
        if self._calibration is None:
            self._calibration = load_calibration(self.root / "calibration")
        return self._calibration

    def cam2world(self, scene_name: str) -> np.ndarray:
        """(4, 4) float64 ``cam2world/<scene>.json``: colour-camera frame -> world frame."""
        if scene_name not in self._cam2world:
            self._cam2world[scene_name] = read_cam2world(self.root / "cam2world" / f"{scene_name}.json")
        return self._cam2world[scene_name].copy()

    def load_sdf(self, scene_name: str) -> SDFGrid | None:
        """``sdf/<scene>_sdf.npy`` (flat, dim^3, indexed x, y, z) with ``sdf/<scene>.json``
        (min, max, dim), world frame, metres; None when the npy file is absent."""
        npy = self.root / "sdf" / f"{scene_name}_sdf.npy"
        meta_path = self.root / "sdf" / f"{scene_name}.json"
        if not npy.is_file():
            return None
        meta = read_json(meta_path)
        if not isinstance(meta, dict) or not {"min", "max", "dim"} <= set(meta):
            raise InputFileError(meta_path, "expected a JSON object with keys 'min', 'max', 'dim'")
        grid_min = _float_array(meta["min"], (3,), meta_path, "'min'")
        grid_max = _float_array(meta["max"], (3,), meta_path, "'max'")
        dim = meta["dim"]
        if isinstance(dim, bool) or not isinstance(dim, (int, float)) or dim != int(dim) or int(dim) < 2:
            raise InputFileError(meta_path, f"'dim' must be an integer >= 2, got {dim!r}")
        dim = int(dim)
        if np.any(grid_max <= grid_min):
            raise InputFileError(meta_path, "'max' must exceed 'min' on every axis")
        try:
            values = np.load(npy, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise InputFileError(npy, f"cannot read the SDF ({e})") from e
        if values.dtype.kind not in "biuf":
            raise InputFileError(npy, f"holds {values.dtype} values, expected floats")
        if values.size != dim ** 3:
            raise InputFileError(npy, f"has {values.size} values, expected dim^3 = {dim ** 3} (dim from {meta_path.name})")
        values = values.astype(np.float32).reshape(dim, dim, dim)
        bad = int(np.count_nonzero(~np.isfinite(values)))
        if bad:
            raise InputFileError(npy, f"{bad} of the SDF's {values.size} values are not finite")
        return SDFGrid(values=values, grid_min=grid_min, grid_max=grid_max, dim=dim)

    def load_scene(self, scene_name: str) -> Scene:
        """``scenes/<scene>.ply`` (world frame), its ``cam2world`` and its SDF (or None)."""
        vertices, faces = read_mesh_file(self.root / "scenes" / f"{scene_name}.ply")
        return Scene(name=scene_name, vertices=vertices, faces=faces, cam2world=self.cam2world(scene_name),
                     sdf=self.load_sdf(scene_name), path=self.root / "scenes" / f"{scene_name}.ply")

    def body_segments(self) -> dict[str, np.ndarray]:
        """``body_segments/<name>.json`` -> {name: (K,) int64 vertex indices from 'verts_ind'};
        {} when the folder is absent."""
        folder = self.root / "body_segments"
        if not folder.is_dir():
            return {}
        out = {}
        for path in sorted(folder.glob("*.json")):
            data = read_json(path)
            if not isinstance(data, dict) or "verts_ind" not in data:
                raise InputFileError(path, "missing key 'verts_ind'")
            try:
                idx = np.asarray(data["verts_ind"], dtype=np.int64).reshape(-1)
            except (TypeError, ValueError):
                raise InputFileError(path, "'verts_ind' is not a list of integers") from None
            out[path.stem] = idx
        return out

    def ground_truth(self, recording: str, frame_name: str) -> dict | None:
        """``ground_truth/<rec>/<frame>.npz`` as {name: array} (synthetic benchmark), or None."""
        path = self.root / "ground_truth" / recording / f"{frame_name}.npz"
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                return {k: data[k] for k in data.files}
        except (OSError, ValueError) as e:
            raise InputFileError(path, f"cannot read the ground truth ({e})") from e
