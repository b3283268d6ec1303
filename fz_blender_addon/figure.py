"""Rendering the comparison figure with Cycles on the CPU; the tiling is ``core.figure``'s.

``figure_steps`` is a generator run on the main thread, one Cycles render per step (so a modal
operator keeps the interface alive between renders), yielding ``(done, total, text)``; it
returns a ``FigureResult``. Per fitted body (one per method): a render through the Kinect
colour camera (transparent film, the body alone, composited over the colour image) and a side
view (the body, the room and the frame's scan, from 90 degrees beside the camera, the walls in
between clipped away). The grid: the colour image and the camera views on the first row, a
legend and the side views on the second.

Every render setting, the scene camera, world, current frame and the objects' render
visibility are saved before each render and restored right after; the temporary cameras,
light and world are removed when the generator ends, fails or is closed.
"""
from __future__ import annotations

import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field

import bpy
import numpy as np
from mathutils import Vector

from . import convert
from .convert import TAG

CELL_WIDTH = 320
SAMPLES = 16
SIDE_DISTANCE_M = 2.6
SIDE_FOV_DEG = 50.0
WORLD_COLOR = (0.62, 0.62, 0.62)
BLANK_COVERAGE = 0.002  # a render covering less than this fraction of its pixels is "blank"


@dataclass
class FigureResult:
    path: str
    size: tuple
    boxes: dict = field(default_factory=dict)      # cell name -> (x0, y0, x1, y1) in the PNG
    coverage: dict = field(default_factory=dict)   # render name -> fraction of pixels showing something
    seconds: dict = field(default_factory=dict)    # render name -> seconds
    warnings: list = field(default_factory=list)
    crop: tuple = ()                               # (u0, v0, width) of the camera cells in the colour image, pixels


class RenderState:
    """Saves the settings a figure render changes; ``restore`` puts them back."""

    def __init__(self, scene):
        self.scene = scene
        r, c = scene.render, scene.cycles
        self._attrs = [(scene, "camera"), (scene, "world"),
                       (r, "engine"), (r, "resolution_x"), (r, "resolution_y"), (r, "resolution_percentage"),
                       (r, "pixel_aspect_x"), (r, "pixel_aspect_y"), (r, "film_transparent"), (r, "filepath"),
                       (r, "use_border"), (r, "use_compositing"), (r, "use_sequencer"), (r, "use_file_extension"),
                       (r.image_settings, "file_format"), (r.image_settings, "color_mode"),
                       (r.image_settings, "color_depth"),
                       (scene.view_settings, "view_transform"), (scene.view_settings, "look"),
                       (scene.view_settings, "exposure"), (scene.view_settings, "gamma"),
                       (c, "device"), (c, "samples"), (c, "use_denoising"), (c, "denoiser"), (c, "max_bounces"),
                       (c, "use_adaptive_sampling")]
        self._values = []
        for owner, attr in self._attrs:
            try:
                self._values.append((owner, attr, getattr(owner, attr)))
            except AttributeError:
                pass
        self._frame = scene.frame_current
        self._hidden = {o.name: o.hide_render for o in scene.objects}
        self._collections = {}
        self._locations = {}

    def show_only(self, visible) -> None:
        names = {o.name for o in visible}
        for o in self.scene.objects:
            o.hide_render = o.name not in names
        for o in visible:
            for coll in o.users_collection:
                if coll.hide_render and coll.name not in self._collections:
                    self._collections[coll.name] = coll
                    coll.hide_render = False

    def move(self, obj, location) -> None:
        if obj.name not in self._locations:
            self._locations[obj.name] = (obj, tuple(obj.location))
        obj.location = location

    def restore(self) -> None:
        for owner, attr, value in reversed(self._values):
            try:
                setattr(owner, attr, value)
            except (AttributeError, TypeError, ReferenceError, ValueError):
                pass
        for o in self.scene.objects:
            if o.name in self._hidden:
                o.hide_render = self._hidden[o.name]
        for coll in self._collections.values():
            coll.hide_render = True
        for obj, loc in self._locations.values():
            try:
                obj.location = loc
            except ReferenceError:
                pass
        self._collections.clear()
        self._locations.clear()
        if self.scene.frame_current != self._frame:
            self.scene.frame_set(self._frame)


def _apply_settings(scene, camera, width, height, aspect, transparent, samples, path, denoise=False):
    r, c = scene.render, scene.cycles
    scene.camera = camera
    r.engine = "CYCLES"
    c.device = "CPU"
    c.samples = int(samples)
    c.use_denoising = bool(denoise)
    if denoise:
        try:
            c.denoiser = "OPENIMAGEDENOISE"
        except TypeError:  # a build without OIDN: Cycles' own choice
            pass
    c.max_bounces = 2
    c.use_adaptive_sampling = True
    r.resolution_x, r.resolution_y, r.resolution_percentage = int(width), int(height), 100
    r.pixel_aspect_x, r.pixel_aspect_y = aspect
    r.film_transparent = bool(transparent)
    r.use_border = False
    r.use_compositing = False
    r.use_sequencer = False
    r.use_file_extension = True
    r.filepath = path
    r.image_settings.file_format = "PNG"
    r.image_settings.color_mode = "RGBA"
    r.image_settings.color_depth = "8"
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0


def _read_png(path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as img:
        return np.asarray(img.convert("RGBA"))


def _world(b: convert.Builder):
    world = b.track(bpy.data.worlds.new("FZ figure world"))
    world[TAG] = "figure"
    world.use_nodes = True
    bg = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
    bg.inputs["Color"].default_value = (*WORLD_COLOR, 1.0)
    bg.inputs["Strength"].default_value = 1.0
    world.color = WORLD_COLOR
    return world


def _sun(b: convert.Builder, direction):
    light = b.track(bpy.data.lights.new("FZ figure sun", "SUN"))
    light[TAG] = "figure"
    light.energy = 2.5
    obj = convert.new_object(b, "FZ figure sun", light, "figure")
    obj.rotation_euler = Vector(direction).to_track_quat("-Z", "Y").to_euler()
    return obj


def _body_centre(context, body) -> np.ndarray:
    return _body_vertices(context, body).mean(0)


CROP_MARGIN = 0.12  # of the bodies' extent, on each side


def crop_box(uv: np.ndarray, width: int, height: int, aspect: float) -> tuple[float, float, float]:
    """(u0, v0, crop width) in image pixels: the box around image points ``uv`` (N, 2) with a
    margin, of the cell's ``aspect`` (width / height, in pixels), inside the image when it fits."""
    lo, hi = uv.min(0), uv.max(0)
    ext = hi - lo
    lo, hi = lo - CROP_MARGIN * ext - 4, hi + CROP_MARGIN * ext + 4
    w = max(hi[0] - lo[0], (hi[1] - lo[1]) * aspect, 16.0)
    w = min(w, float(width), float(height) * aspect)
    h = w / aspect
    cu, cv = (lo + hi) / 2.0
    u0 = float(np.clip(cu - w / 2.0, 0.0, width - w))
    v0 = float(np.clip(cv - h / 2.0, 0.0, height - h))
    return u0, v0, float(w)


def _project(c2w, intr, points) -> np.ndarray:
    """(N, 2) pixel coordinates (OpenCV, the mirrored colour image) of world points (N, 3)."""
    w2c = np.linalg.inv(np.asarray(c2w, np.float64))
    p = np.asarray(points, np.float64) @ w2c[:3, :3].T + w2c[:3, 3]
    z = np.maximum(p[:, 2], 1e-6)
    return np.stack([intr.fx * p[:, 0] / z + intr.cx, intr.fy * p[:, 1] / z + intr.cy], axis=1)


def _side_focal(side_c2w, points, cw: int, ch: int, f: float) -> float:
    """The focal length (pixels) at which ``points`` fill a cw x ch side view centred on the
    camera's axis, with the crop margin (never wider than ``f``'s field of view)."""
    w2c = np.linalg.inv(side_c2w)
    p = np.asarray(points, np.float64) @ w2c[:3, :3].T + w2c[:3, 3]
    z = np.maximum(p[:, 2], 1e-3)
    half_u = float(np.abs(p[:, 0] / z).max()) * (1 + 2 * CROP_MARGIN)
    half_v = float(np.abs(p[:, 1] / z).max()) * (1 + 2 * CROP_MARGIN)
    fit = min((cw / 2.0) / max(half_u, 1e-6), (ch / 2.0) / max(half_v, 1e-6))
    return max(f, fit)


def _body_vertices(context, body) -> np.ndarray:
    """(V, 3) world vertices of a body as Blender shows it now (deformed)."""
    dg = context.evaluated_depsgraph_get()
    ev = body.evaluated_get(dg)
    mesh = ev.to_mesh()
    try:
        co = np.zeros(len(mesh.vertices) * 3, np.float32)
        mesh.vertices.foreach_get("co", co)
    finally:
        ev.to_mesh_clear()
    m = np.array(body.matrix_world)
    v = co.reshape(-1, 3).astype(np.float64)
    return v @ m[:3, :3].T + m[:3, 3]


def legend_lines(recording, frame_name, frame_number, bodies, scans: bool = False, regions: bool = False) -> list[str]:
    """The legend cell's text: the frame, each method's metrics in their units (the better
    direction in a header: the raster font has no arrows), what the side views' points are."""
    from .metric_text import FORMATS, value_text
    from .rig_builder import body_metrics, frame_slot

    lines = [recording, f"frame {frame_number}: {frame_name}",
             "NC, VNC: higher is better; PM: lower"]
    for method, body in bodies:
        slot = frame_slot(body, frame_number)
        m = {k: v[slot] for k, v in body_metrics(body).items()} if slot is not None else {}
        lines.append(f"{method}: " + "  ".join(f"{FORMATS[k][0]} {value_text(k, m.get(k))}" for k in ("nc", "vnc", "pm")))
    if scans:
        lines.append("side: pink points = the depth scan")
    if regions:
        lines.append("teal = free zone, violet = shadow volume")
    return lines


def _home(rig) -> tuple:
    """Where a rig stands without the side-by-side offset (its placement)."""
    off = np.asarray(rig.get("fz_offset", (0.0, 0.0, 0.0)), np.float64)
    return tuple(np.asarray(rig.location, np.float64) - off)


def figure_steps(context, bodies, data_root: str, recording: str, frame_name: str, frame_number: int, path: str,
                 cell_width: int = CELL_WIDTH, samples: int = SAMPLES, regions: bool = False):
    """Generator: render and compose the figure (see the module docstring). ``bodies``:
    [(method, body object)], each with a fit at Blender frame ``frame_number``. The camera
    views are cropped to the bodies (one crop for all, so they compare), the side views
    framed on each body; ``regions``: the frame's free zone and shadow volume in the side
    views too."""
    import time

    from ..core import figure as tiles
    from . import tasks
    from .rig_builder import rig_of

    scene = context.scene
    colour = tasks.color_image(data_root, recording, frame_name)
    c2w, intr = tasks.camera_of(data_root, recording)
    cw = int(cell_width)
    ch = max(1, int(round(cw * intr.height / intr.width)))
    total = 2 * len(bodies) + 1
    tmp = convert.Builder(scene)
    tmpdir = tempfile.mkdtemp(prefix="fz_figure_")
    result = FigureResult(path=str(path), size=(0, 0))
    try:
        kinect = convert.camera_object(tmp, "FZ figure camera", c2w, intr.fx, intr.fy, intr.cx, intr.cy,
                                       intr.width, intr.height)
        world = _world(tmp)
        cam_pos = np.asarray(c2w[:3, 3], np.float64)
        view = np.asarray(c2w[:3, 2], np.float64)
        sun = _sun(tmp, (0.5 * view[0], 0.5 * view[1], -0.8))
        temps = [kinect, sun]
        for o in temps:
            scene.collection.objects.link(o)
        scans = [o for o in scene.objects if o.get(TAG) == "scan" and o.get("fz_recording") == recording
                 and o.get("fz_frame") == frame_name]
        region_objs = [o for o in scene.objects if o.get(TAG) in ("free_zone", "shadow_volume")
                       and o.get("fz_recording") == recording and o.get("fz_frame") == frame_name] if regions else []
        if regions and not region_objs:
            result.warnings.append(f"no regions of frame {frame_number} to show: run Compute Regions first")
        rooms = [o for o in scene.objects if o.get(TAG) == "scene"]
        # one crop of the colour camera for every body: the bodies fill the camera cells
        verts = {}
        for method, body in bodies:
            state = RenderState(scene)
            try:
                rig = rig_of(body)
                if rig is not None:
                    state.move(rig, _home(rig))
                scene.frame_set(int(frame_number))
                verts[method] = _body_vertices(context, body)
            finally:
                state.restore()
        u0, v0, crop_w = crop_box(np.concatenate([_project(c2w, intr, v) for v in verts.values()]),
                                  intr.width, intr.height, cw / ch)
        s = cw / crop_w
        cropped = convert.camera_object(tmp, "FZ figure crop camera", c2w, intr.fx * s, intr.fy * s,
                                        (intr.cx - u0) * s, (intr.cy - v0) * s, cw, ch)
        scene.collection.objects.link(cropped)
        temps.append(cropped)
        colour_crop = colour[int(round(v0)):int(round(v0 + crop_w / (cw / ch))), int(round(u0)):int(round(u0 + crop_w))]
        result.crop = (u0, v0, crop_w)
        cam_cells, side_cells = [], []
        done = 0
        for method, body in bodies:
            rig = rig_of(body)
            for view_name in ("camera", "side"):
                state = RenderState(scene)
                try:
                    if rig is not None:
                        state.move(rig, _home(rig))  # side-by-side offsets do not belong in the figure
                    scene.frame_set(int(frame_number))
                    scene.world = world
                    out = os.path.join(tmpdir, f"{len(cam_cells) + len(side_cells):02d}.png")
                    if view_name == "camera":
                        state.show_only([body, sun])
                        _apply_settings(scene, cropped, cw, ch, convert.pixel_aspect(intr.fx, intr.fy), True, samples, out)
                    else:
                        centre = _body_centre(context, body)
                        side_c2w = tiles.side_view_cam2world(centre, cam_pos, distance=SIDE_DISTANCE_M)
                        f = _side_focal(side_c2w, verts[method], cw, ch,
                                        cw / (2.0 * math.tan(math.radians(SIDE_FOV_DEG) / 2.0)))
                        side = convert.camera_object(tmp, "FZ figure side camera", side_c2w, f, f, (cw - 1) / 2.0,
                                                     (ch - 1) / 2.0, cw, ch)
                        side.data.clip_start = max(0.05, SIDE_DISTANCE_M - 1.2)
                        scene.collection.objects.link(side)
                        temps.append(side)
                        state.show_only([body, sun, *rooms, *scans, *region_objs])
                        _apply_settings(scene, side, cw, ch, (1.0, 1.0), False, samples, out, denoise=True)
                    t0 = time.monotonic()
                    bpy.ops.render.render(write_still=True)
                    result.seconds[f"{method} {view_name}"] = time.monotonic() - t0
                finally:
                    state.restore()
                img = _read_png(out)
                key = f"{method} {view_name}"
                if view_name == "camera":
                    result.coverage[key] = float((img[:, :, 3] > 127).mean())
                    cam_cells.append(tiles.alpha_over(tiles.resize(colour_crop, cw, ch), img))
                else:
                    diff = np.abs(img[:, :, :3].astype(np.float64) / 255.0 - _srgb(WORLD_COLOR)).max(axis=2)
                    result.coverage[key] = float((diff > 0.06).mean())
                    side_cells.append(img[:, :, :3])
                if result.coverage[key] < BLANK_COVERAGE:
                    result.warnings.append(f"the {view_name} view of {method} shows (almost) nothing")
                done += 1
                yield done, total, f"rendered {key}"
        legend = tiles.text_cell(legend_lines(recording, frame_name, frame_number, bodies,
                                              scans=bool(scans), regions=bool(region_objs)), cw, ch)
        cells = [[tiles.resize(colour, cw, ch), *cam_cells], [legend, *side_cells]]
        labels = ["colour image", *[m for m, _ in bodies]]
        grid, boxes = tiles.compose_grid(cells, col_labels=labels, row_labels=["camera", "side"], return_boxes=True)
        tiles.save_png(grid, path)
        result.size = (int(grid.shape[1]), int(grid.shape[0]))
        names = [["colour"] + [f"{m} camera" for m, _ in bodies], ["legend"] + [f"{m} side" for m, _ in bodies]]
        result.boxes = {names[r][c]: boxes[r][c] for r in range(2) for c in range(len(names[r]))}
        done += 1
        yield done, total, "saved"
        return result
    finally:
        tmp.rollback()
        shutil.rmtree(tmpdir, ignore_errors=True)


def _srgb(linear) -> np.ndarray:
    """Linear RGB -> sRGB-encoded values in [0, 1] (what the 'Standard' view writes)."""
    c = np.asarray(linear, np.float64)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)
