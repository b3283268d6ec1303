"""Test harness for the Blender extension: a tiny PROX-layout fixture and a child process that
registers the extension with the bpy module, runs its operators headless and reports facts.

Why a child process: there is one Blender per process (bpy cannot be restarted), and a process
that exits with classes still registered can hang. The child registers the
extension the way Blender installs extensions (a user repository whose folder holds a link named
``fz_blender_addon`` to the source folder, then ``addon_utils.enable("bl_ext.dev.fz_blender_addon")``),
runs every check, unregisters, and writes what it saw to a JSON file; the pytest side
(``tests/test_blender_extension.py``) asserts on that JSON. Run it by hand with::

    .venv/bin/python tests/blender_harness.py [WORK_DIR]

The child only *reports* (values, error messages, counts); it asserts nothing itself, so one run
shows every problem at once.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
REPO_NAME = "dev"
EXTENSION_ID = "fz_blender_addon"
MODULE = f"bl_ext.{REPO_NAME}.{EXTENSION_ID}"

# -- the fixture: a tiny PROX-layout dataset --------------------------------------------------
COLOR_W, COLOR_H = 1920, 1080
DEPTH_W, DEPTH_H = 512, 424
COLOR_K = [[1060.53, 0.0, 951.30], [0.0, 1060.38, 536.77], [0.0, 0.0, 1.0]]  # Kinect v2 colour (PROX)
IR_K = [[365.456, 0.0, 254.878], [0.0, 365.456, 205.395], [0.0, 0.0, 1.0]]
SCENE = "Room"
REC = "Room_00001_01"  # 3 good frames
REC_PARTIAL = "Room_00001_02"  # frame 0 good, frame 1 with an unreadable depth png, frame 2 nobody
REC_NO_SCENE = "Nowhere_00001_01"  # its scene has no ply and no cam2world
ROOM_EXTENTS = (4.0, 5.0, 2.6)  # box room, metres, world frame (z up, floor at z = 0)
BODY_DEPTH_M, WALL_DEPTH_M = 2.0, 3.2
BODY_RGB = (250, 40, 40)  # colour of the body rectangle in the (mirrored) colour image
BODY_RECT = (820, 300, 1000, 760)  # (u0, v0, u1, v1) mirrored colour pixels of frame 0's mask
BODY_SHIFT_PX = 60  # each later frame moves the body right by this many (mirrored) pixels ...
BODY_GROW_PX = 30  # ... and widens it by this many, so every frame has its own point count


def frame_name(i: int) -> str:
    """PROX-style frame name (``s001_frame_00001__00.00.00.033`` for i = 1)."""
    ms = int(round(i * 33.3))
    return f"s001_frame_{i:05d}__00.00.{ms // 1000:02d}.{ms % 1000:03d}"


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def cam2world() -> np.ndarray:
    """(4, 4) colour camera (OpenCV: x right, y down, z forward) -> world (z up): the camera
    stands at (0.3, -2.2, 1.4), looks along +y, turned 10 degrees left and tilted 15 degrees down."""
    base = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # columns: camera axes in world
    r = _rot_z(np.radians(10.0)) @ base @ _rot_x(np.radians(-15.0))
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = (0.3, -2.2, 1.4)
    return m


def body_rect(i: int) -> tuple[int, int, int, int]:
    u0, v0, u1, v1 = BODY_RECT
    return (u0 + BODY_SHIFT_PX * i, v0, u1 + (BODY_SHIFT_PX + BODY_GROW_PX) * i, v1)


def _write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def _calibration() -> tuple[dict, dict]:
    view = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
    color = {"camera_mtx": COLOR_K, "k": [0.0] * 5, "view_mtx": view, "R": [0.0, 0.0, 0.0], "T": [0.0, 0.0, 0.0],
             "f": [COLOR_K[0][0], COLOR_K[1][1]], "c": [COLOR_K[0][2], COLOR_K[1][2]]}
    ir = {"camera_mtx": IR_K, "k": [0.0] * 5, "view_mtx": view, "R": [0.0, 0.0, 0.0], "T": [0.0, 0.0, 0.0],
          "f": [IR_K[0][0], IR_K[1][1]], "c": [IR_K[0][2], IR_K[1][2]]}
    return color, ir


def _frame_images(i: int):
    """(colour RGB, depth uint16, mask uint8) of frame i, all in the *mirrored* frame."""
    u0, v0, u1, v1 = body_rect(i)
    u = np.linspace(0, 160, COLOR_W)[None, :].repeat(COLOR_H, 0)
    v = np.linspace(0, 160, COLOR_H)[:, None].repeat(COLOR_W, 1)
    color = np.stack([u, v, np.full_like(u, 90)], axis=-1).astype(np.uint8)
    color[v0:v1, u0:u1] = BODY_RGB
    mask = np.full((COLOR_H, COLOR_W), 255, np.uint8)
    mask[v0:v1, u0:u1] = 0
    # Depth: a wall, and the body plane over a depth-pixel box that covers the mask with a margin
    # (colour and IR cameras share their centre here: view_mtx = [I|0]).
    kc, kd = np.asarray(COLOR_K), np.asarray(IR_K)
    du = lambda uc: int((uc - kc[0, 2]) / kc[0, 0] * kd[0, 0] + kd[0, 2])  # noqa: E731
    dv = lambda vc: int((vc - kc[1, 2]) / kc[1, 1] * kd[1, 1] + kd[1, 2])  # noqa: E731
    depth = np.full((DEPTH_H, DEPTH_W), int(WALL_DEPTH_M * 8000), np.uint16)
    depth[dv(v0) - 4:dv(v1) + 4, du(u0) - 4:du(u1) + 4] = int(BODY_DEPTH_M * 8000)
    return color, depth, mask


def _keypoints(i: int) -> dict:
    u0, v0, u1, v1 = body_rect(i)
    rng = np.random.default_rng(i)
    xy = np.stack([rng.uniform(u0 + 10, u1 - 10, 25), rng.uniform(v0 + 10, v1 - 10, 25)], axis=1)
    pose = np.hstack([xy, np.full((25, 1), 0.8)])
    return {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": pose.ravel().tolist(),
                                        "face_keypoints_2d": [], "hand_left_keypoints_2d": [],
                                        "hand_right_keypoints_2d": [], "gender_gt": "female"}]}


def _write_frame(root: Path, rec: str, i: int, empty_mask: bool = False) -> None:
    import cv2

    name = frame_name(i + 1)
    color, depth, mask = _frame_images(i)
    if empty_mask:
        mask[:] = 255
    r = root / "recordings" / rec
    for sub in ("Color", "Depth", "BodyIndexColor"):
        (r / sub).mkdir(parents=True, exist_ok=True)
    # On disk the Kinect images are not mirrored: flip what the reader will flip back.
    assert cv2.imwrite(str(r / "Color" / f"{name}.jpg"), cv2.flip(color[:, :, ::-1], 1), [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert cv2.imwrite(str(r / "Depth" / f"{name}.png"), cv2.flip(depth, 1))
    assert cv2.imwrite(str(r / "BodyIndexColor" / f"{name}.png"), cv2.flip(mask, 1))
    _write_json(root / "keypoints" / rec / f"{name}_keypoints.json", _keypoints(i))


def build_fixture(root) -> Path:
    """Write the tiny dataset under ``root`` (see the constants above); returns ``root``."""
    import trimesh

    root = Path(root)
    color, ir = _calibration()
    _write_json(root / "calibration" / "Color.json", color)
    _write_json(root / "calibration" / "IR.json", ir)
    box = trimesh.creation.box(extents=ROOM_EXTENTS)
    box.apply_translation((0.0, 0.0, ROOM_EXTENTS[2] / 2))
    (root / "scenes").mkdir(parents=True, exist_ok=True)
    box.export(root / "scenes" / f"{SCENE}.ply")
    _write_json(root / "cam2world" / f"{SCENE}.json", cam2world().tolist())
    for i in range(3):
        _write_frame(root, REC, i)
    _write_frame(root, REC_PARTIAL, 0)
    _write_frame(root, REC_PARTIAL, 1)
    (root / "recordings" / REC_PARTIAL / "Depth" / f"{frame_name(2)}.png").write_bytes(b"not a png")
    _write_frame(root, REC_PARTIAL, 2, empty_mask=True)
    _write_frame(root, REC_NO_SCENE, 0)
    return root


# -- running the child -----------------------------------------------------------------------
def run_harness(work_dir, timeout: float = 150.0) -> dict:
    """Build the fixture under ``work_dir``, run the Blender checks in a child process and
    return ``{"returncode", "seconds", "stdout", "stderr", "facts"}`` (facts: the child's JSON,
    or None when it wrote none)."""
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    data = build_fixture(work / "data")
    return _run_child(["--child", str(data), str(work)], work, work / "facts.json", timeout)


def checked(result: dict) -> dict:
    """A child's result (``run_harness``, ``run_fit_harness``), once it exited 0 and wrote its facts."""
    assert result["returncode"] == 0, f"child exited {result['returncode']}:\n{result['stderr']}"
    assert result["facts"] is not None, result["stderr"]
    return result


def facts_of(result: dict) -> dict:
    """The facts of a checked child result, once no check raised (every traceback shown)."""
    f = result["facts"]
    assert f["errors"] == {}, "\n".join(f"--- {k}\n{v}" for k, v in f["errors"].items())
    return f


def _run_child(args: list[str], work: Path, out: Path, timeout: float) -> dict:
    """Run this file with ``args`` + ``out`` in a child process; collect the JSON it writes."""
    if out.exists():
        out.unlink()
    t0 = time.monotonic()
    try:
        proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), *args, str(out)],
                              cwd=str(work), capture_output=True, text=True, timeout=timeout)
        rc, stdout, stderr = proc.returncode, proc.stdout, proc.stderr
    except subprocess.TimeoutExpired as e:
        rc = "timeout"
        stdout = e.stdout.decode(errors="replace") if isinstance(e.stdout, bytes) else (e.stdout or "")
        stderr = e.stderr.decode(errors="replace") if isinstance(e.stderr, bytes) else (e.stderr or "")
    facts = json.loads(out.read_text()) if out.is_file() else None
    return {"returncode": rc, "seconds": time.monotonic() - t0, "stdout": stdout[-6000:],
            "stderr": stderr[-6000:], "facts": facts}


# -- the child: everything below runs with bpy ------------------------------------------------
def load_module(path, name: str | None = None):
    """Import a Python file by path (a tool, ``batch_fit.py``, a module of the extension alone)."""
    import importlib.util

    path = Path(path)
    spec = importlib.util.spec_from_file_location(name or path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def panel_recorder():
    """``tests/panel_recorder.py``: its ``RecordingLayout`` stands in for ``UILayout`` to run the
    panels' ``draw()`` headless (``record_panels``, ``panel_items``)."""
    return load_module(ROOT / "tests" / "panel_recorder.py", "fz_panel_recorder")


def register_from_source(bpy, work: Path) -> None:
    """Make ``work/repo`` a user extension repository named ``REPO_NAME`` whose ``EXTENSION_ID``
    folder is a link to this source folder; ``addon_utils.enable(MODULE)`` then registers it."""
    repo = work / "repo"
    repo.mkdir(parents=True, exist_ok=True)
    link = repo / EXTENSION_ID
    if not link.exists():
        link.symlink_to(ROOT, target_is_directory=True)
    bpy.context.preferences.extensions.repos.new(name=REPO_NAME, module=REPO_NAME, custom_directory=str(repo),
                                                 source="USER")


def disable_extension(addon_utils, facts: dict, module: str = MODULE) -> None:
    """Unregister the extension at the end of a child: a failure goes to ``facts['errors']``,
    the time it took to ``facts['timings']`` (when the child keeps timings)."""
    t0 = time.monotonic()
    try:
        addon_utils.disable(module, default_set=True)
    except Exception:
        facts["errors"]["disable"] = traceback.format_exc()
    if "timings" in facts:
        facts["timings"]["disable"] = time.monotonic() - t0


def operator_rna(bpy, idname: str):
    """The RNA type of operator ``idname`` (``group.name``), or None when it is not registered."""
    group, name = idname.split(".")
    try:
        return getattr(getattr(bpy.ops, group), name).get_rna_type()
    except (KeyError, AttributeError):
        return None


def call_operator(op, **kwargs) -> dict:
    """Run an operator; {'result', 'error'}: bpy raises RuntimeError with the ERROR reports."""
    try:
        return {"result": sorted(op(**kwargs)), "error": None}
    except RuntimeError as e:
        return {"result": None, "error": str(e)}


def fact_recorder(facts: dict, out: Path, t_start: float):
    """``(save, step)`` for a child: ``save()`` writes ``facts`` to ``out``; ``@step(name)`` runs a
    check at once and stores what it returns (or its traceback, under ``facts['errors']``)."""
    def save():
        facts["timings"]["total"] = time.monotonic() - t_start
        out.write_text(json.dumps(facts, indent=1, default=str))

    def step(name):
        def wrap(fn):
            t0 = time.monotonic()
            try:
                facts[name] = fn()
            except Exception:
                facts["errors"][name] = traceback.format_exc()
            facts["timings"][name] = time.monotonic() - t0
            save()
            return fn
        return wrap
    return save, step


# Failure injection: ``patch_attr(owner, attr, replacement)`` returns ``apply()``, which swaps
# ``owner.attr`` for ``replacement(original)`` and returns the undo.
def evaluated_vertices(bpy, obj) -> np.ndarray:
    """(V, 3) float64 vertices of ``obj`` after its modifiers (the armature), object space."""
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    me = ev.to_mesh()
    try:
        co = np.zeros(len(me.vertices) * 3)
        me.vertices.foreach_get("co", co)
    finally:
        ev.to_mesh_clear()
    return co.reshape(-1, 3)


def capture_fit_work(tasks) -> dict:
    """Wrap ``tasks.fit_work`` so every batch it returns is kept: the dict it fills maps the
    request's methods (a tuple) to the last ``FitBatch`` fitted for them."""
    captured: dict = {}
    real_fit_work = tasks.fit_work

    def capturing_fit_work(req):
        work_fn = real_fit_work(req)

        def w(progress, should_stop):
            res = work_fn(progress, should_stop)
            captured[tuple(req.methods)] = res
            return res
        return w
    tasks.fit_work = capturing_fit_work
    return captured


def patch_attr(owner, attr, replacement):
    def apply():
        original = getattr(owner, attr)
        setattr(owner, attr, replacement(original))
        return lambda: setattr(owner, attr, original)
    return apply


def raising(original):
    def f(*a, **k):
        raise RuntimeError("injected failure")
    return f


def failing_commit(original):
    """Wraps a ``convert.Builder`` step so that the builder fails when it commits."""
    def f(b, *a, **k):
        original(b, *a, **k)
        b.defer(lambda: (_ for _ in ()).throw(RuntimeError("injected failure at commit")), lambda: None)
    return f


def _child(data_root: Path, work: Path, out: Path) -> None:  # noqa: C901 - one long, linear script
    os.environ["BLENDER_USER_RESOURCES"] = str(work / "blender_user")  # before bpy is imported
    facts: dict = {"errors": {}, "timings": {}}
    t_start = time.monotonic()
    save, step = fact_recorder(facts, out, t_start)

    import bpy  # noqa: I001 - bpy first: it puts Blender's own modules (addon_utils) on the path
    import addon_utils
    from mathutils import Vector
    from bpy_extras.object_utils import world_to_camera_view

    facts["timings"]["import_bpy"] = time.monotonic() - t_start
    facts["blender"] = bpy.app.version_string
    register_from_source(bpy, work)
    scene = bpy.context.scene

    def counts():
        return {"objects": len(bpy.data.objects), "meshes": len(bpy.data.meshes), "cameras": len(bpy.data.cameras),
                "images": len(bpy.data.images), "materials": len(bpy.data.materials),
                "collections": len(bpy.data.collections), "node_groups": len(bpy.data.node_groups),
                "scene_children": len(scene.collection.children), "scene_objects": len(scene.objects),
                "scene_camera": scene.camera.name if scene.camera else None,
                "resolution": [scene.render.resolution_x, scene.render.resolution_y],
                "pixel_aspect": [scene.render.pixel_aspect_x, scene.render.pixel_aspect_y]}

    call = call_operator

    def settings(root=str(data_root), rec=REC, frames="0", method="fz-tsv"):
        p = scene.fz_fit
        p.data_root, p.recording, p.frames, p.method = root, rec, frames, method

    enabled = {}
    try:
        t0 = time.monotonic()
        mod = addon_utils.enable(MODULE, default_set=True)
        facts["timings"]["enable"] = time.monotonic() - t0
        enabled["module"] = getattr(mod, "__name__", None)
        save()
        from importlib import import_module
        convert = sys.modules.get(f"{MODULE}.fz_blender_addon.convert")  # imported by the operators
        engine = import_module(f"{MODULE}.core.data.prox")  # the engine, as the extension sees it

        @step("registration")
        def _():
            prefs = bpy.context.preferences.addons[MODULE].preferences
            main = getattr(bpy.types, "FZ_PT_main", None)
            rec = panel_recorder()
            drawn = rec.record_panels(bpy, [bpy.types.FZ_PT_main, bpy.types.FZ_PT_import])
            props = rec.panel_items(drawn, "prop")
            ops = {o["idname"]: {"exists": o["exists"], "props_ok": o["exists"] and not o.get("bad_props")}
                   for o in rec.panel_items(drawn, "operator")}
            from importlib import import_module
            paths = import_module(f"{MODULE}.core.paths")
            props_mod = import_module(f"{MODULE}.fz_blender_addon.properties")

            def _search():
                settings()
                found = props_mod._recording_search(scene.fz_fit, bpy.context, "room")
                settings(root="/no/such/folder")
                none = props_mod._recording_search(scene.fz_fit, bpy.context, "")
                return {"found": found, "bad_root": none}
            return {
                "module": enabled["module"],
                "prefs_idname": type(prefs).bl_idname,
                "prefs": {k: getattr(prefs, k) for k in ("body_model", "smplx_model_dir", "quality")},
                "prefs_enums": {k: sorted(i.identifier for i in type(prefs).bl_rna.properties[k].enum_items)
                                for k in ("body_model", "quality")},
                "scene_props": {k: getattr(scene.fz_fit, k) for k in ("data_root", "recording", "frames", "method")},
                "method_enum": sorted(i.identifier for i in scene.fz_fit.bl_rna.properties["method"].enum_items),
                "operators": {n: hasattr(bpy.types, n) for n in ("FZ_OT_import_scene", "FZ_OT_import_frame")},
                "panel": {"space": main.bl_space_type, "region": main.bl_region_type, "category": main.bl_category},
                "panel_props": [e["prop"] for e in props if e["exists"]],
                "panel_bad_props": [e["prop"] for e in props if not e["exists"]] + [
                    f"{p['idname']}: {p['error']}" for p in drawn if p["error"]],
                "panel_operators": ops,
                "cache_dir": str(paths._cache_dir[0]) if paths._cache_dir[0] else None,
                "fz_cache_env": os.environ.get("FZ_CACHE_DIR"),
                "user_resources": os.environ["BLENDER_USER_RESOURCES"],
                "recording_search": _search(),
            }

        # -- failures first, on the untouched start-up scene: nothing may be left behind ----------
        def failing(name, op, setup=None, patch=None, **kwargs):
            before = counts()
            undo = patch() if patch else None
            try:
                res = call(op, **kwargs)
            finally:
                if undo:
                    undo()
            after = counts()
            res["left_behind"] = {k: [before[k], after[k]] for k in before if before[k] != after[k]}
            facts.setdefault("failures", {})[name] = res
            save()

        @step("failure_setup")
        def _():
            from importlib import import_module
            return {"convert_module": convert is not None, "engine_module": engine is not None,
                    "errors_module": import_module(f"{MODULE}.core.errors").__name__}

        settings(root="")
        failing("empty_root_scene", bpy.ops.fz.import_scene)
        failing("empty_root_frame", bpy.ops.fz.import_frame)
        settings(root=str(data_root / "no_such_folder"))
        failing("wrong_folder_scene", bpy.ops.fz.import_scene)
        failing("wrong_folder_frame", bpy.ops.fz.import_frame)
        settings(root=str(data_root / "recordings"))
        failing("not_a_dataset", bpy.ops.fz.import_scene)
        settings(rec=REC_NO_SCENE)
        failing("missing_scene", bpy.ops.fz.import_scene)
        failing("missing_cam2world_frame", bpy.ops.fz.import_frame)
        settings(rec="NoSuchRecording_00001_01")
        failing("missing_recording_scene", bpy.ops.fz.import_scene)
        failing("missing_recording_frame", bpy.ops.fz.import_frame)
        settings(frames="99")
        failing("frame_out_of_range", bpy.ops.fz.import_frame)
        settings(frames="not_a_frame")
        failing("unknown_frame", bpy.ops.fz.import_frame)
        settings(rec=REC_PARTIAL, frames="1")
        failing("broken_depth", bpy.ops.fz.import_frame)
        settings(rec=REC_PARTIAL, frames="2")
        failing("empty_scan", bpy.ops.fz.import_frame)
        settings(rec=REC_PARTIAL, frames="1:3")
        failing("no_frame_loads", bpy.ops.fz.import_frame)
        settings()
        failing("missing_ply_file", bpy.ops.fz.import_scene, filepath=str(data_root / "scenes" / "Nope.ply"))

        def raising_second(original):
            calls = []

            def f(*a, **k):
                calls.append(1)
                if len(calls) == 2:
                    raise RuntimeError("injected failure")
                return original(*a, **k)
            return f

        if convert is not None:
            failing("inject_camera", bpy.ops.fz.import_scene, patch=patch_attr(convert, "camera_object", raising))
            failing("inject_background", bpy.ops.fz.import_scene,
                    patch=patch_attr(convert, "camera_background", raising))
            failing("inject_commit", bpy.ops.fz.import_scene,
                    patch=patch_attr(convert, "match_render_to_camera", failing_commit))
            settings(frames="0:3")
            failing("inject_second_scan", bpy.ops.fz.import_frame,
                    patch=patch_attr(convert, "point_cloud_object", raising_second))
            settings()

        # -- imports that work -------------------------------------------------------------------
        ds = engine.ProxDataset(data_root)
        frames = ds.frames(REC)

        @step("import_scene")
        def _():
            import trimesh

            settings(frames="1")
            before = counts()
            res = call(bpy.ops.fz.import_scene)
            coll = scene.collection.children.get(f"FZ {SCENE}")
            objs = {o.name: o.type for o in coll.objects} if coll else {}
            room = bpy.data.objects.get(SCENE)
            cam = bpy.data.objects.get(f"{SCENE} camera")
            ref = trimesh.load(str(data_root / "scenes" / f"{SCENE}.ply"), process=False, force="mesh")
            verts = np.zeros(len(room.data.vertices) * 3, np.float32)
            room.data.vertices.foreach_get("co", verts)
            c2w = np.asarray(ds.cam2world(SCENE))
            cam_m = np.array(cam.matrix_world)
            bg = cam.data.background_images[0] if len(cam.data.background_images) else None
            img = bg.image if bg else None
            # Look through the camera: project frame 1's scan (world frame) with Blender's camera and
            # compare with the pinhole projection of the same points in the colour-camera frame.
            frame = ds.load_frame(REC, frames[1])
            kmat = np.asarray(COLOR_K)
            uv_cv = (frame.scan_cam @ kmat.T)[:, :2] / frame.scan_cam[:, 2:3]
            sel = np.linspace(0, len(frame.scan_world) - 1, 400).astype(int)
            uv_bl = []
            for p in frame.scan_world[sel]:
                x, y, _z = world_to_camera_view(scene, cam, Vector(p.tolist()))
                uv_bl.append([x * COLOR_W - 0.5, (1.0 - y) * COLOR_H - 0.5])
            uv_bl = np.asarray(uv_bl)
            on_mask = frame.mask[np.clip(np.round(uv_bl[:, 1]).astype(int), 0, COLOR_H - 1),
                                 np.clip(np.round(uv_bl[:, 0]).astype(int), 0, COLOR_W - 1)]
            # The file on disk is not mirrored: under the projected points, its *mirrored* pixels
            # must be the body's colour, which is why the background is shown with use_flip_x.
            body_hits = None
            if img is not None:
                px = np.zeros(img.size[0] * img.size[1] * 4, np.float32)
                img.pixels.foreach_get(px)
                px = px.reshape(img.size[1], img.size[0], 4)  # Blender rows: bottom to top
                cols = (COLOR_W - 1 - np.round(uv_bl[:, 0])).astype(int)
                rows = (COLOR_H - 1 - np.round(uv_bl[:, 1])).astype(int)
                rgb = px[rows, cols, :3]
                body_hits = float(np.mean((rgb[:, 0] > 0.8) & (rgb[:, 1] < 0.3)))
            return {
                "call": res, "before": before, "after": counts(),
                "collection": coll.name if coll else None, "objects": objs,
                "room_vertices": len(room.data.vertices), "room_faces": len(room.data.polygons),
                "ref_vertices": len(ref.vertices), "ref_faces": len(ref.faces),
                "room_vertex_error": float(np.abs(verts.reshape(-1, 3) - np.asarray(ref.vertices)).max()),
                "room_matrix_identity": bool(np.allclose(np.array(room.matrix_world), np.eye(4))),
                "room_materials": [m.name for m in room.data.materials],
                "camera_type": cam.type, "scene_camera": scene.camera.name if scene.camera else None,
                "lens": cam.data.lens, "sensor_width": cam.data.sensor_width, "sensor_fit": cam.data.sensor_fit,
                "shift": [cam.data.shift_x, cam.data.shift_y],
                "intrinsics": dict(cam.data["fz_intrinsics"]),
                "camera_position_error": float(np.abs(cam_m[:3, 3] - c2w[:3, 3]).max()),
                "camera_view_dir_error": float(np.abs(-cam_m[:3, 2] - c2w[:3, 2]).max()),  # Blender looks down -z
                "camera_up_error": float(np.abs(cam_m[:3, 1] + c2w[:3, 1]).max()),  # Blender +y = OpenCV -y
                "resolution": [scene.render.resolution_x, scene.render.resolution_y],
                "background": None if bg is None else {
                    "image": img.name if img else None, "filepath": bpy.path.abspath(img.filepath) if img else None,
                    "size": list(img.size) if img else None, "flip_x": bg.use_flip_x,
                    "frame_method": bg.frame_method, "shown": cam.data.show_background_images},
                "expected_background": str(ds.color_path(REC, frames[1])),
                "projection_points": len(sel),
                "projection_error_px": float(np.abs(uv_bl - uv_cv[sel]).max()),
                "projected_on_mask": float(on_mask.mean()),
                "background_body_hits": body_hits,
            }

        @step("import_frame")
        def _():
            settings(frames="0")
            before = counts()
            res = call(bpy.ops.fz.import_frame)
            frame = ds.load_frame(REC, frames[0])
            coll = scene.collection.children.get(f"FZ {REC}")
            obj = bpy.data.objects.get(f"{REC} {frames[0]}")
            mesh = obj.data
            co = np.zeros(len(mesh.vertices) * 3, np.float32)
            mesh.vertices.foreach_get("co", co)
            attr = mesh.color_attributes.get("Col")
            col = np.zeros(len(mesh.vertices) * 4, np.float32)
            if attr is not None:
                attr.data.foreach_get("color_srgb", col)
            mods = [(m.type, m.node_group.name if m.type == "NODES" and m.node_group else None) for m in obj.modifiers]
            dg = bpy.context.evaluated_depsgraph_get()
            instances = [(i.object.type, len(i.object.data.points)) for i in dg.object_instances
                         if i.object.original == obj and i.object.type == "POINTCLOUD"]
            return {
                "call": res, "before": before, "after": counts(),
                "collection": coll.name if coll else None, "in_collection": obj.name in coll.objects if coll else False,
                "object": obj.name, "type": obj.type, "vertices": len(mesh.vertices), "edges": len(mesh.edges),
                "faces": len(mesh.polygons), "scan_points": int(len(frame.scan_world)),
                "vertex_error": float(np.abs(co.reshape(-1, 3) - frame.scan_world).max()),
                "matrix_identity": bool(np.allclose(np.array(obj.matrix_world), np.eye(4))),
                "color_attribute": None if attr is None else [attr.data_type, attr.domain],
                "color_error": float(np.abs(col.reshape(-1, 4)[:, :3] - frame.scan_colors).max()),
                "materials": [m.name for m in mesh.materials],
                "material_uses_attribute": any(n.type == "ATTRIBUTE" and n.attribute_name == "Col"
                                               for n in mesh.materials[0].node_tree.nodes) if mesh.materials else False,
                "modifiers": mods, "evaluated_pointclouds": instances,
                "props": {k: obj.get(k) for k in ("fz_recording", "fz_frame", "fz_scene", "fz_kind")},
            }

        @step("import_frame_range")
        def _():
            settings(frames="0:3")
            before = counts()
            res = call(bpy.ops.fz.import_frame)
            coll = scene.collection.children.get(f"FZ {REC}")
            got = {}
            for i, name in enumerate(frames[:3]):
                obj = bpy.data.objects.get(f"{REC} {name}.001") or bpy.data.objects.get(f"{REC} {name}")
                got[name] = {"vertices": len(obj.data.vertices) if obj else None,
                             "scan_points": int(len(ds.load_frame(REC, name).scan_world))}
            return {"call": res, "before": before, "after": counts(), "frames": got,
                    "collection_objects": len(coll.objects) if coll else None,
                    "collections_named_rec": sum(1 for c in bpy.data.collections if c.name.startswith(f"FZ {REC}"))}

        @step("import_frame_partial")
        def _():
            settings(rec=REC_PARTIAL, frames="0:2")
            before = counts()
            res = call(bpy.ops.fz.import_frame)
            coll = scene.collection.children.get(f"FZ {REC_PARTIAL}")
            return {"call": res, "before": before, "after": counts(),
                    "objects": sorted(o.name for o in coll.objects) if coll else None,
                    "expected": [f"{REC_PARTIAL} {ds.frames(REC_PARTIAL)[0]}"]}

        @step("import_scene_file")
        def _():
            settings(root="", rec="")
            # the dataset's import above is reused by a second import: remove it to import afresh
            earlier = [o for o in scene.objects if o.get("fz_kind") in ("scene", "camera") and o.get("fz_scene") == SCENE]
            bpy.data.batch_remove(earlier + [o.data for o in earlier])
            before = counts()
            res_guess = call(bpy.ops.fz.import_scene, filepath=str(data_root / "scenes" / f"{SCENE}.ply"))
            mid = counts()
            res_explicit = call(bpy.ops.fz.import_scene, filepath=str(data_root / "scenes" / f"{SCENE}.ply"),
                                cam2world_path=str(data_root / "cam2world" / f"{SCENE}.json"))
            colls = [c.name for c in scene.collection.children if c.name.startswith(f"FZ {SCENE}")]
            cams = [o.name for o in bpy.data.objects if o.type == "CAMERA" and o.get("fz_scene") == SCENE]
            return {"guess": res_guess, "explicit": res_explicit, "before": before, "mid": mid, "after": counts(),
                    "collections": colls, "cameras": cams}

        @step("camera_unit")
        def _():
            """convert.camera_object alone, with exaggerated, non-square intrinsics."""
            rng = np.random.default_rng(3)
            fx, fy, cx, cy, w, h = 900.0, 1250.0, 700.3, 310.8, 1600, 900
            c2w = np.eye(4)
            c2w[:3, :3] = _rot_z(0.7) @ _rot_x(2.0)
            c2w[:3, 3] = (1.0, 2.0, 0.5)
            saved = counts()
            with convert.Builder(scene) as b:
                cam = convert.camera_object(b, "unit camera", c2w, fx, fy, cx, cy, w, h)
                coll = convert.new_collection(b, "unit")
                b.link_object(cam, coll)
                b.link_collection(coll)
                convert.match_render_to_camera(b, scene, cam, fx, fy, w, h)
            pts_cam = np.stack([rng.uniform(-1, 1, 200), rng.uniform(-1, 1, 200), rng.uniform(1, 4, 200)], axis=1)
            pts_world = pts_cam @ c2w[:3, :3].T + c2w[:3, 3]
            uv_cv = np.stack([fx * pts_cam[:, 0] / pts_cam[:, 2] + cx, fy * pts_cam[:, 1] / pts_cam[:, 2] + cy], axis=1)
            uv_bl = []
            for p in pts_world:
                x, y, _z = world_to_camera_view(scene, cam, Vector(p.tolist()))
                uv_bl.append([x * w - 0.5, (1.0 - y) * h - 0.5])
            err = float(np.abs(np.asarray(uv_bl) - uv_cv).max())
            bpy.data.batch_remove([cam, cam.data, coll])
            return {"projection_error_px": err, "saved": saved}

        @step("render")
        def _():
            """A tiny Cycles render through the imported camera: the scan's points must show up."""
            cam = bpy.data.objects.get(f"{SCENE} camera")
            scene.camera = cam
            render = scene.render
            render.resolution_x, render.resolution_y = COLOR_W, COLOR_H
            render.pixel_aspect_x = render.pixel_aspect_y = 1.0
            render.resolution_percentage = 5
            render.engine = "CYCLES"
            scene.cycles.samples = 1
            scene.cycles.device = "CPU"
            render.film_transparent = True
            hidden = []
            for o in scene.objects:
                if o.get("fz_kind") != "scan" or o.get("fz_frame") != frames[0]:
                    hidden.append(o)
                    o.hide_render = True
            render.filepath = str(work / "render.png")
            render.image_settings.file_format = "PNG"
            render.image_settings.color_mode = "RGBA"
            t0 = time.monotonic()
            bpy.ops.render.render(write_still=True)
            seconds = time.monotonic() - t0
            for o in hidden:
                o.hide_render = False
            img = bpy.data.images.load(str(work / "render.png"))
            px = np.zeros(img.size[0] * img.size[1] * 4, np.float32)
            img.pixels.foreach_get(px)
            alpha = px.reshape(-1, 4)[:, 3]
            bpy.data.images.remove(img)
            return {"seconds": seconds, "size": [int(COLOR_W * 0.05), int(COLOR_H * 0.05)],
                    "covered_pixels": int((alpha > 0.5).sum())}
    except Exception:
        facts["errors"]["child"] = traceback.format_exc()
    finally:
        disable_extension(addon_utils, facts)
        still = [n for n in dir(bpy.types) if n.startswith(("FZ_OT_", "FZ_PT_", "FZ_Scene", "FZ_Addon"))]
        facts["unregistered"] = {
            "classes_left": still, "operator_gone": operator_rna(bpy, "fz.import_scene") is None,
            "scene_pointer_left": hasattr(bpy.types.Scene, "fz_fit"),
            "addon_left": MODULE in bpy.context.preferences.addons,
        }
        save()


def _child_zip(zip_path: Path, data_root: Path, work: Path, out: Path) -> None:
    """Install a built zip the way a user does (Install from Disk), use it, disable it."""
    os.environ["BLENDER_USER_RESOURCES"] = str(work / "blender_user_zip")
    facts: dict = {"errors": {}}
    import bpy  # noqa: I001
    import addon_utils

    module = f"bl_ext.user_default.{EXTENSION_ID}"
    try:
        facts["install"] = sorted(bpy.ops.extensions.package_install_files(
            filepath=str(zip_path), repo="user_default", enable_on_install=True))
        facts["enabled"] = module in bpy.context.preferences.addons
        facts["prefs_idname"] = type(bpy.context.preferences.addons[module].preferences).bl_idname
        p = bpy.context.scene.fz_fit
        p.data_root, p.recording, p.frames = str(data_root), REC, "0"
        facts["import_scene"] = sorted(bpy.ops.fz.import_scene())
        facts["import_frame"] = sorted(bpy.ops.fz.import_frame())
        facts["objects"] = sorted(o.name for o in bpy.context.scene.objects if o.get("fz_kind"))
        facts["engine_file"] = sys.modules[f"{module}.core.data.prox"].__file__
    except Exception:
        facts["errors"]["child"] = traceback.format_exc()
    finally:
        disable_extension(addon_utils, facts, module)
        facts["classes_left"] = [n for n in dir(bpy.types) if n.startswith(("FZ_OT_", "FZ_PT_"))]
        out.write_text(json.dumps(facts, indent=1, default=str))


def run_zip_install(zip_path, work_dir, timeout: float = 120.0) -> dict:
    """Install ``zip_path`` into a fresh Blender user folder in a child process and import a
    scene and a frame of the fixture with it; returns like ``run_harness``."""
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    data = work / "data" if (work / "data").is_dir() else build_fixture(work / "data")
    return _run_child(["--child-zip", str(zip_path), str(data), str(work)], work, work / "zip_facts.json", timeout)


# == fitting, regions, figure, export: a synthetic recording, a fast config ====================
# Built by ``build_fit_fixture`` with the engine's own generator (``core.synth``), one chair
# scene, two frames; plus a recording with nobody in it and one whose scene is missing.
FIT_SEED = 3  # a seed whose chair recording keeps both frames (the motion does not hit the furniture)
FIT_EMPTY_REC = "SynChair000_00002_01"  # one frame: no keypoints, an empty body mask
FIT_NO_SCENE_REC = "Nowhere_00001_01"  # frames, but no scenes/Nowhere.ply nor cam2world/Nowhere.json
# A fast config for every method (every method has every table, so one list serves them all; the
# warm-start stages stay each method's own, since stages are named per method).
FAST_OVERRIDES = ["optim.max_iter=1", "optim.max_outer=1", "init.max_iter=3", "init.yaw_sweep_deg=180.0",
                  "init.always_flip=false", 'init.postures=["upright"]', "warm_start.max_outer=1",
                  "visibility.body_raycast=false", "freezone.dim=24", "tsv.n_points=256"]


def build_fit_fixture(root, model=None) -> dict:
    """A tiny synthetic PROX-layout dataset under ``root`` (``core.synth``: one chair recording of
    two frames, SDF 32^3), plus ``FIT_EMPTY_REC`` and ``FIT_NO_SCENE_REC``. Returns
    ``{"root", "recording", "frames"}``."""
    import dataclasses
    import shutil

    from core.synth.generate import PRESETS, generate

    root = Path(root)
    cfg = dataclasses.replace(PRESETS["demo"], seed=FIT_SEED, scene_types=("chair",), recordings_per_type=1,
                              frames_per_recording=2, sdf_dim=32, previews=False)
    rows = generate(root, cfg, model=model, progress=False, overwrite=True)
    rec = rows[0]["recording"]
    frames = sorted(r["frame"] for r in rows if r["recording"] == rec)
    src = root / "recordings" / rec
    f0 = frames[0]
    for new in (FIT_EMPTY_REC, FIT_NO_SCENE_REC):
        dst = root / "recordings" / new
        for sub, ext in (("Color", "jpg"), ("Depth", "png"), ("BodyIndexColor", "png")):
            (dst / sub).mkdir(parents=True, exist_ok=True)
            shutil.copy(src / sub / f"{f0}.{ext}", dst / sub / f"{f0}.{ext}")
        (root / "keypoints" / new).mkdir(parents=True, exist_ok=True)
        shutil.copy(root / "keypoints" / rec / f"{f0}_keypoints.json", root / "keypoints" / new / f"{f0}_keypoints.json")
    import cv2

    empty = root / "recordings" / FIT_EMPTY_REC
    mask = cv2.imread(str(empty / "BodyIndexColor" / f"{f0}.png"), cv2.IMREAD_UNCHANGED)
    mask[:] = 255
    assert cv2.imwrite(str(empty / "BodyIndexColor" / f"{f0}.png"), mask)
    _write_json(root / "keypoints" / FIT_EMPTY_REC / f"{f0}_keypoints.json", {"version": 1.3, "people": []})
    return {"root": str(root), "recording": rec, "frames": frames}


def run_fit_harness(work_dir, fixture: dict, timeout: float = 400.0) -> dict:
    """Run the fitting checks (``_child_fit``) on ``fixture`` (``build_fit_fixture``) in a child
    process; returns like ``run_harness``."""
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    (work / "fixture.json").write_text(json.dumps(fixture))
    return _run_child(["--child-fit", str(work / "fixture.json"), str(work)], work, work / "fit_facts.json", timeout)


def run_batch(args: list[str], cwd, timeout: float = 300.0) -> dict:
    """``python batch_fit.py -- ARGS`` in a child process: {'returncode', 'seconds', 'stdout', 'stderr'}."""
    env = dict(os.environ)
    env.pop("BLENDER_USER_RESOURCES", None)  # the script makes its own
    t0 = time.monotonic()
    try:
        proc = subprocess.run([sys.executable, str(ROOT / "batch_fit.py"), "--", *args], cwd=str(cwd),
                              capture_output=True, text=True, timeout=timeout, env=env)
        rc, out, err = proc.returncode, proc.stdout, proc.stderr
    except subprocess.TimeoutExpired as e:
        rc, out, err = "timeout", str(e.stdout or ""), str(e.stderr or "")
    return {"returncode": rc, "seconds": time.monotonic() - t0, "stdout": out[-6000:], "stderr": err[-6000:]}


class _FakeEvent:
    def __init__(self, type_, value="NOTHING"):
        self.type, self.value = type_, value


def _child_fit(fixture_path: Path, work: Path, out: Path) -> None:  # noqa: C901 - one long, linear script
    os.environ["BLENDER_USER_RESOURCES"] = str(work / "blender_user")
    # the engine's usual cache (as `make test` sets it), not the fresh Blender user folder's, or
    # Anny's cache would be rebuilt (about a minute) on every run
    os.environ.setdefault("FZ_CACHE_DIR", str(Path.home() / ".cache" / "fz_fit"))
    fixture = json.loads(fixture_path.read_text())
    data_root, REC_F, FR = Path(fixture["root"]), fixture["recording"], fixture["frames"]
    facts: dict = {"errors": {}, "timings": {}, "failures": {}}
    t_start = time.monotonic()
    save, step = fact_recorder(facts, out, t_start)

    import bpy  # noqa: I001
    import addon_utils
    from importlib import import_module

    facts["timings"]["import_bpy"] = time.monotonic() - t_start

    register_from_source(bpy, work)
    scene = bpy.context.scene

    def counts():
        d = bpy.data
        return {"objects": len(d.objects), "meshes": len(d.meshes), "armatures": len(d.armatures),
                "actions": len(d.actions), "materials": len(d.materials), "collections": len(d.collections),
                "node_groups": len(d.node_groups), "cameras": len(d.cameras), "lights": len(d.lights),
                "worlds": len(d.worlds), "scene_children": len(scene.collection.children),
                "scene_objects": len(scene.objects), "frame_range": [scene.frame_start, scene.frame_end],
                "frame_current": scene.frame_current, "fps": scene.render.fps,
                "scene_camera": scene.camera.name if scene.camera else None,
                "engine": scene.render.engine, "resolution": [scene.render.resolution_x, scene.render.resolution_y],
                "world": scene.world.name if scene.world else None, "film_transparent": scene.render.film_transparent,
                "view_transform": scene.view_settings.view_transform}

    call = call_operator

    def settings(root=str(data_root), rec=REC_F, frames="0:2", method="fz-tsv", overrides=None, results=""):
        p = scene.fz_fit
        p.data_root, p.recording, p.frames, p.method = root, rec, frames, method
        p.overrides = "; ".join(FAST_OVERRIDES if overrides is None else overrides)
        p.results_root = results

    def world_vertices(obj):
        m = np.array(obj.matrix_world)
        return evaluated_vertices(bpy, obj) @ m[:3, :3].T + m[:3, 3]

    try:
        t0 = time.monotonic()
        addon_utils.enable(MODULE, default_set=True)
        facts["timings"]["enable"] = time.monotonic() - t0
        tasks = import_module(f"{MODULE}.fz_blender_addon.tasks")
        rb = import_module(f"{MODULE}.fz_blender_addon.rig_builder")
        jobs = import_module(f"{MODULE}.fz_blender_addon.jobs")
        jobop = import_module(f"{MODULE}.operators.job_operator")
        fig_op = import_module(f"{MODULE}.operators.render_figure")
        fit_op = import_module(f"{MODULE}.operators.fit")
        body_mod = import_module(f"{MODULE}.core.body")
        rig_mod = import_module(f"{MODULE}.core.body.rig")
        writer = import_module(f"{MODULE}.core.data.writer")
        prox = import_module(f"{MODULE}.core.data.prox")
        ds = prox.ProxDataset(data_root)

        real_fit_work = tasks.fit_work  # the engine's, unwrapped, for the runs driven by hand below
        captured = capture_fit_work(tasks)

        def rig_of_body(body):
            import torch

            params = rb.body_params(body)
            n = len(body["fz_frames"])
            model = body_mod.load_body_model("anny")
            return rig_mod.build_rig(model, [{k: torch.as_tensor(v[t:t + 1]) for k, v in params.items()}
                                            for t in range(n)])

        def body_facts(body):
            rig_obj = body.parent
            action = rig_obj.animation_data.action if rig_obj and rig_obj.animation_data else None
            fcurves = list(action.fcurves) if action is not None else []
            key_counts = sorted({len(fc.keyframe_points) for fc in fcurves})
            key_frames = sorted({round(k.co[0], 3) for fc in fcurves for k in fc.keyframe_points})
            rig = rig_of_body(body)
            bone_err, skin_err = [], []
            off = np.asarray(rig_obj["fz_offset"], np.float64)  # side by side: moved along
            for t, f in enumerate(body["fz_frame_numbers"]):
                scene.frame_set(int(f))
                heads = np.array([(np.array(rig_obj.matrix_world) @ np.array(rig_obj.pose.bones[n].matrix))[:3, 3]
                                  for n in rig.bone_names])
                bone_err.append(float(np.abs(heads - (rig.posed[t, :, :3, 3] + off)).max()))
                skin_err.append(float(np.abs(world_vertices(body) - (rig.skin(t) + off)).max()))
            mods = [(m.type, m.object.name if getattr(m, "object", None) else None) for m in body.modifiers]
            return {
                "name": body.name, "rig": rig_obj.name if rig_obj else None, "rig_type": rig_obj.type if rig_obj else None,
                "collections": [c.name for c in body.users_collection],
                "rig_collections": [c.name for c in rig_obj.users_collection] if rig_obj else [],
                "bones": len(rig_obj.data.bones) if rig_obj else 0, "rig_bones": len(rig.bone_names),
                "vertex_groups": len(body.vertex_groups), "vertices": len(body.data.vertices),
                "rig_vertices": int(len(rig.rest_vertices)), "modifiers": mods,
                "parent_is_rig": body.parent == rig_obj, "rig_matrix_identity_rotation":
                    bool(np.allclose(np.array(rig_obj.matrix_world)[:3, :3], np.eye(3))) if rig_obj else False,
                "rig_location": list(rig_obj["fz_offset"]) if rig_obj else None,
                "fcurves": len(fcurves), "key_counts": key_counts, "key_frames": key_frames,
                "quaternion_fcurves": sum(fc.data_path.endswith("rotation_quaternion") for fc in fcurves),
                "location_fcurves": sum(fc.data_path.endswith(".location") for fc in fcurves),
                "interpolations": sorted({k.interpolation for fc in fcurves for k in fc.keyframe_points}),
                "rotation_modes": sorted({pb.rotation_mode for pb in rig_obj.pose.bones}) if rig_obj else [],
                "bone_error": max(bone_err), "skin_error": max(skin_err),
                "frames": list(body["fz_frames"]), "frame_numbers": list(body["fz_frame_numbers"]),
                "method": body.get("fz_method"), "recording": body.get("fz_recording"),
                "metrics": {k: list(v) for k, v in body["fz_metrics"].to_dict().items()},
                "metrics_mean": body["fz_metrics_mean"].to_dict(),
                "param_dims": body["fz_param_dims"].to_dict(),
                "materials": [m.name for m in body.data.materials],
                "material_color": list(body.data.materials[0].diffuse_color)[:3] if body.data.materials else None,
            }

        @step("registration")
        def _():
            ops = ("fz.fit_body", "fz.fit_sequence", "fz.compare_methods", "fz.compute_regions",
                   "fz.render_figure", "fz.export_result")
            return {"operators": {idname: operator_rna(bpy, idname) is not None for idname in ops},
                    "panels": {n: hasattr(bpy.types, n) for n in ("FZ_PT_fit", "FZ_PT_analyse", "FZ_PT_body",
                                                                  "FZ_PT_advanced")},
                    "scene_props": sorted(k for k in ("results_root", "overrides", "compare_offset", "show_free_zone",
                                                      "show_shadow_volume", "figure_path", "export_dir")
                                          if hasattr(scene.fz_fit, k)),
                    "background": bpy.app.background}

        # -- bad input: an error report, nothing left behind -------------------------------------
        def failing(name, op, setup=None, patch=None, **kwargs):
            if setup:
                setup()
            before = counts()
            undo = patch() if patch else None
            t0 = time.monotonic()
            try:
                res = call(op, **kwargs)
            finally:
                if undo:
                    undo()
            res["seconds"] = time.monotonic() - t0
            after = counts()
            res["left_behind"] = {k: [before[k], after[k]] for k in before if before[k] != after[k]}
            res["busy_after"] = jobs.busy()
            facts["failures"][name] = res
            save()

        t_fail = time.monotonic()
        scene.frame_set(1)
        settings(root="")
        failing("empty_root", bpy.ops.fz.fit_body)
        settings(root=str(data_root / "no_such_folder"))
        failing("wrong_folder", bpy.ops.fz.fit_sequence)
        failing("wrong_folder_regions", bpy.ops.fz.compute_regions)
        settings(rec="NoSuch_00001_01")
        failing("missing_recording", bpy.ops.fz.fit_sequence)
        settings(rec=FIT_NO_SCENE_REC, frames="0")
        failing("no_scene", bpy.ops.fz.fit_body)
        settings(rec=FIT_EMPTY_REC, frames="0")
        failing("no_person", bpy.ops.fz.fit_body)
        failing("no_person_sequence", bpy.ops.fz.fit_sequence)
        failing("no_person_regions", bpy.ops.fz.compute_regions)
        settings(frames="0:2")
        failing("frame_outside", bpy.ops.fz.fit_body, setup=lambda: scene.frame_set(99))
        scene.frame_set(1)
        failing("bad_frames", bpy.ops.fz.fit_sequence, frames="7:9")
        failing("bad_override", bpy.ops.fz.fit_body, setup=lambda: setattr(scene.fz_fit, "overrides", "optim.bogus.x=1"))
        settings()
        failing("unknown_method_key", bpy.ops.fz.compare_methods,
                setup=lambda: setattr(scene.fz_fit, "overrides", "nosuchtable=1; optim.nosuch.x=2"))
        settings()
        failing("figure_without_bodies", bpy.ops.fz.render_figure)
        failing("export_without_body", bpy.ops.fz.export_result)
        facts["timings"]["failures"] = time.monotonic() - t_fail

        # -- imports, then fits that work -----------------------------------------------------------
        @step("imports")
        def _():
            settings(frames="0")
            a = call(bpy.ops.fz.import_scene)
            settings(frames="0:2")
            b = call(bpy.ops.fz.import_frame)
            return {"scene": a, "frames": b}

        @step("fit_sequence")
        def _():
            settings(frames="0:2")
            scene.frame_start, scene.frame_end, scene.render.fps = 10, 250, 24
            before = counts()
            t0 = time.monotonic()
            res = call(bpy.ops.fz.fit_sequence)
            seconds = time.monotonic() - t0
            body = bpy.data.objects.get(f"fz-tsv {REC_F}")
            f = body_facts(body)
            # the panel follows the active object: body, its rig, then something else
            recorder = panel_recorder()
            bpy.context.view_layer.objects.active = body
            polls = {"body": bpy.types.FZ_PT_body.poll(bpy.context)}
            body_panel = recorder.record_panels(bpy, [bpy.types.FZ_PT_body])
            # the warning flags as the panel shows them (the fit's own flags are put back)
            kept_flags = list(body.get("fz_flags", []))
            flag_labels = {}
            for flag in ("implausible", "unsupported", "no_depth"):
                body["fz_flags"] = [flag] * len(kept_flags)
                flag_labels[flag] = [e["text"] for e in recorder.panel_items(
                    recorder.record_panels(bpy, [bpy.types.FZ_PT_body]), "label")]
            body["fz_flags"] = kept_flags
            bpy.context.view_layer.objects.active = body.parent
            polls["rig"] = bpy.types.FZ_PT_body.poll(bpy.context)
            bpy.context.view_layer.objects.active = bpy.data.objects.get(fixture.get("scene", "")) or \
                next(o for o in scene.objects if o.get("fz_kind") == "scene")
            polls["room"] = bpy.types.FZ_PT_body.poll(bpy.context)
            drawn = body_panel + recorder.record_panels(
                bpy, [getattr(bpy.types, n) for n in ("FZ_PT_fit", "FZ_PT_analyse", "FZ_PT_advanced")])
            ops_ok = {o["idname"]: o["exists"] for o in recorder.panel_items(drawn, "operator")}
            bad_props = [e["prop"] for e in recorder.panel_items(drawn, "prop") if not e["exists"]] + [
                f"{d['idname']}: {d['error']}" for d in drawn if d["error"]]
            return {"call": res, "seconds": seconds, "before": before, "after": counts(), "body": f,
                    "panel_labels": [e["text"] for e in recorder.panel_items(body_panel, "label")],
                    "panel_flag_labels": flag_labels,
                    "panel_polls": polls, "panel_operators": ops_ok, "panel_bad_props": bad_props}

        @step("fit_body")
        def _():
            settings(frames="0", results=str(work / "results"))
            scene.frame_set(2)
            before = counts()
            res = call(bpy.ops.fz.fit_body)
            body = bpy.context.view_layer.objects.active
            f = body_facts(body) if body is not None and body.get("fz_kind") == "body" else None
            ply = writer.fit_paths(work / "results" / "fz-tsv", REC_F, FR[1])["mesh"]
            ply_err = None
            if ply.is_file() and body is not None:
                verts, _ = writer.read_fit_mesh(ply)
                scene.frame_set(2)
                ply_err = float(np.abs(world_vertices(body) - verts).max())
            settings()
            return {"call": res, "before": before, "after": counts(), "body": f, "ply": str(ply),
                    "ply_written": ply.is_file(), "run_json": (work / "results" / "fz-tsv" / "run.json").is_file(),
                    "ply_error": ply_err}

        @step("threaded")
        def _():
            """The worker-thread path the interface takes, driven by hand (no timers in the module):
            the same state machine as the modal operator, fed with fake TIMER / ESC events."""
            req = fit_op.fit_request(bpy.context, names=FR[:1])
            result = {}

            class FakeOp(jobop.JobOperator):
                def __init__(self, work_fn, key):
                    self.reports, self._title, self._work_fn, self._key = [], "test fit", work_fn, key

                def report(self, kind, msg):
                    self.reports.append([sorted(kind), msg])

                def finish(self, context, res):
                    result[self._key] = res
                    return {"FINISHED"}

            def drive(op, first_event=None, after_first=None):
                op.begin_modal(bpy.context, work=op._work_fn)
                busy = jobs.busy()
                seen, ret, t0 = set(), None, time.monotonic()
                if first_event is not None:
                    esc = op.modal(bpy.context, first_event)
                    if after_first is not None:
                        after_first()
                else:
                    esc = None
                while ret is None and time.monotonic() - t0 < 120:
                    time.sleep(0.05)
                    passthrough = op.modal(bpy.context, _FakeEvent("MOUSEMOVE"))
                    r = op.modal(bpy.context, _FakeEvent("TIMER"))
                    seen.add(tuple(op._job.last_progress[:2]))
                    if r != {"PASS_THROUGH"}:
                        ret = r
                return {"ret": sorted(ret) if ret else None, "busy_while_running": busy,
                        "other_events": sorted(passthrough), "progress_states": len(seen),
                        "esc": sorted(esc) if esc else None, "reports": op.reports}

            full = drive(FakeOp(real_fit_work(req), "full"))
            full["fitted"] = result["full"].fitted if "full" in result else None
            full["busy_after"] = jobs.busy()
            # Esc right away: the worker stops at its next check, nothing is fitted. The worker
            # waits for the press before it starts, so that the press lands before the worker's
            # first check whatever the scheduler does (with the scene and the model cached, the
            # worker can otherwise reach its first frame before the main thread sends Esc)
            pressed = threading.Event()
            cancel_work = real_fit_work(fit_op.fit_request(bpy.context, names=FR[:2]))

            def after_the_press(progress, should_stop):
                pressed.wait(30.0)
                return cancel_work(progress, should_stop)

            cancel = drive(FakeOp(after_the_press, "cancel"), first_event=_FakeEvent("ESC", "PRESS"),
                           after_first=pressed.set)
            b2 = result.get("cancel")
            cancel.update(cancelled=b2.cancelled if b2 else None, fitted=b2.fitted if b2 else None,
                          busy_after=jobs.busy())
            return {"full": full, "cancel": cancel}

        @step("regions")
        def _():
            settings()
            scene.frame_set(1)
            body = bpy.data.objects.get(f"fz-tsv {REC_F}")
            rb.select_only(bpy.context, [body], active=body)
            before = counts()
            res = call(bpy.ops.fz.compute_regions)
            objs = {o.get("fz_kind"): o for o in scene.objects if o.get("fz_kind") in ("free_zone", "shadow_volume")}
            fz, sv = objs.get("free_zone"), objs.get("shadow_volume")
            # the same request straight through the engine
            ref = jobs.Job("ref", tasks.regions_work(tasks.RegionsRequest(
                data_root=str(data_root), recording=REC_F, frame=FR[0], overrides=tuple(FAST_OVERRIDES),
                params=rb.body_params(body, 0)))).run_sync()
            first = {"names": sorted(o.name for o in objs.values()),
                     "points": {"free_zone": fz["fz_points"], "shadow_volume": sv["fz_points"]},
                     "shown": {"free_zone": len(fz.data.vertices), "shadow_volume": len(sv.data.vertices)},
                     "points_limit": scene.fz_fit.region_points,
                     "materials": [fz.data.materials[0].name, sv.data.materials[0].name],
                     "colors": [list(fz.data.materials[0].diffuse_color)[:3],
                                list(sv.data.materials[0].diffuse_color)[:3]],
                     "collection": [c.name for c in fz.users_collection],
                     "centre_source": fz.get("fz_centre_source"),
                     "evaluated_points": [len(p.points) for inst in bpy.context.evaluated_depsgraph_get().object_instances
                                          if inst.object.original in (fz, sv) and inst.object.type == "POINTCLOUD"
                                          for p in [inst.object.data]]}
            p = scene.fz_fit
            p.show_free_zone = False
            hidden = {"fz": [fz.hide_viewport, fz.hide_render], "sv": [sv.hide_viewport, sv.hide_render]}
            p.show_free_zone = True
            p.show_shadow_volume = False
            hidden2 = {"fz": [fz.hide_viewport, fz.hide_render], "sv": [sv.hide_viewport, sv.hide_render]}
            p.show_shadow_volume = True
            mid = counts()
            # again, with nothing selected: around the scan, replacing the first two
            rb.select_only(bpy.context, [], active=None)
            bpy.context.view_layer.objects.active = None
            res2 = call(bpy.ops.fz.compute_regions)
            objs2 = [o for o in scene.objects if o.get("fz_kind") in ("free_zone", "shadow_volume")]
            return {"call": res, "before": before, "mid": mid, "after": counts(), **first,
                    "engine_points": {"free_zone": int(len(ref.free_zone)), "shadow_volume": int(len(ref.shadow_volume))},
                    "hidden_fz_off": hidden, "hidden_sv_off": hidden2,
                    "call2": res2, "after_second": len(objs2), "names2": sorted(o.name for o in objs2),
                    "centre_source2": sorted(o.get("fz_centre_source") for o in objs2)}

        @step("compare")
        def _():
            settings()
            scene.frame_set(1)
            before = counts()
            t0 = time.monotonic()
            res = call(bpy.ops.fz.compare_methods)
            seconds = time.monotonic() - t0
            coll = scene.collection.children.get(f"FZ compare {REC_F} frame 1")
            bodies = [o for o in coll.objects if o.get("fz_kind") == "body"] if coll else []
            per = {b.get("fz_method"): body_facts(b) for b in bodies}
            return {"call": res, "seconds": seconds, "before": before, "after": counts(),
                    "collection": coll.name if coll else None, "bodies": per}

        @step("compare_side_by_side")
        def _():
            """The side-by-side option, on the batch of the compare above (no refit)."""
            batch = captured.get(tuple(import_module(f"{MODULE}.core.fit.config").COMPARED))
            real = tasks.fit_work
            tasks.fit_work = lambda req: (lambda progress, should_stop: batch)
            n_colls = len(bpy.data.collections)
            try:
                scene.fz_fit.compare_offset = 1.0
                res = call(bpy.ops.fz.compare_methods)
            finally:
                tasks.fit_work = real
                scene.fz_fit.compare_offset = 0.0
            coll = scene.collection.children.get(f"FZ compare {REC_F} frame 1")  # the same frame: replaced in place
            rigs = {o.get("fz_method"): list(o["fz_offset"]) for o in coll.objects if o.get("fz_kind") == "rig"} if coll else {}
            new_name = coll.name if coll else None
            c2w = ds.cam2world(ds.scene_name(REC_F))
            x = np.array([c2w[0, 0], c2w[1, 0], 0.0])
            x /= np.linalg.norm(x)
            body = next(o for o in coll.objects if o.get("fz_kind") == "body" and o.get("fz_method") == "prox-d")
            return {"call": res, "rig_locations": rigs, "camera_x": x.tolist(), "prox_d": body_facts(body),
                    "collection": new_name, "new_collections": len(bpy.data.collections) - n_colls,
                    "bodies_in_collection": sum(o.get("fz_kind") == "body" for o in coll.objects)}

        @step("build_failures")
        def _():
            """Failures while building a fitted body, on cached fits: nothing may be left behind."""
            batch = captured.get(("fz-tsv",))
            real = tasks.fit_work
            tasks.fit_work = lambda req: (lambda progress, should_stop: batch)
            try:
                scene.frame_start, scene.frame_end = 5, 60
                failing("inject_properties", bpy.ops.fz.fit_sequence,
                        patch=patch_attr(rb, "store_fit_properties", raising))
                failing("inject_keyframes", bpy.ops.fz.fit_sequence, patch=patch_attr(rb, "write_keyframes", raising))
                failing("inject_commit", bpy.ops.fz.fit_sequence, patch=patch_attr(rb, "set_frame_range", failing_commit))
            finally:
                tasks.fit_work = real
            return {"frame_range_kept": [scene.frame_start, scene.frame_end]}

        @step("figure")
        def _():
            settings()
            scene.frame_set(1)
            compare_coll = scene.collection.children.get(f"FZ compare {REC_F} frame 1")
            body = next(o for o in compare_coll.objects if o.get("fz_kind") == "body" and o.get("fz_method") == "fz-tsv")
            rb.select_only(bpy.context, [body], active=body)
            path = work / "figure.png"
            before = counts()
            res = call(bpy.ops.fz.render_figure, filepath=str(path), cell_width=160, samples=4)
            after = counts()
            from PIL import Image

            info = dict(fig_op.LAST)
            cells = {}
            if path.is_file():
                img = np.asarray(Image.open(path).convert("RGB")).astype(np.float64)
                for name, (x0, y0, x1, y1) in info.get("boxes", {}).items():
                    c = img[y0:y1, x0:x1]
                    cells[name] = {"variance": float(c.var()), "size": [x1 - x0, y1 - y0],
                                   "not_white": float((np.abs(c - 255.0).max(axis=2) > 8).mean())}
                colour = img[info["boxes"]["colour"][1]:info["boxes"]["colour"][3],
                             info["boxes"]["colour"][0]:info["boxes"]["colour"][2]]
                for m in ("fz-tsv", "prox-d", "smplify-d"):
                    b = info["boxes"].get(f"{m} camera")
                    if b:
                        cells[f"{m} camera"]["differs_from_colour"] = float(
                            (np.abs(img[b[1]:b[3], b[0]:b[2]] - colour).max(axis=2) > 20).mean())
                whole = {"variance": float(img.var()), "size": [img.shape[1], img.shape[0]]}
            else:
                whole = None
            return {"call": res, "before": before, "after": after, "path": str(path), "png": whole,
                    "cells": cells, "coverage": info.get("coverage"), "seconds": info.get("seconds"),
                    "warnings": info.get("warnings"), "busy_after": jobs.busy(),
                    "figure_image": "FZ figure" in bpy.data.images}

        @step("export")
        def _():
            body = bpy.data.objects.get(f"fz-tsv {REC_F}")
            rb.select_only(bpy.context, [body], active=body)
            folder = work / "export"
            sel_before = sorted(o.name for o in bpy.context.selected_objects)
            range_before = [scene.frame_start, scene.frame_end, scene.frame_current]
            res = call(bpy.ops.fz.export_result, directory=str(folder))
            base = folder / f"fz-tsv_{REC_F}" / f"fz-tsv_{REC_F}"  # a folder per body
            files = {ext: (base.with_suffix(ext)).is_file() for ext in (".fbx", ".abc", ".npz")}
            sizes = {ext: base.with_suffix(ext).stat().st_size for ext in files if files[ext]}
            pkls = [writer.fit_paths(base.parent / "fz-tsv", REC_F, fr)["pkl"] for fr in FR]
            npz = dict(np.load(base.with_suffix(".npz"))) if files[".npz"] else {}
            pkl0 = writer.read_fit(pkls[0]) if pkls[0].is_file() else {}
            stored = rb.body_params(body)
            out_facts = {"call": res, "files": files, "sizes": sizes, "pkls": [p.is_file() for p in pkls],
                         "npz_keys": sorted(npz), "npz_shapes": {k: list(v.shape) for k, v in npz.items()},
                         "npz_transl_error": float(np.abs(npz["transl"] - stored["transl"]).max()) if npz else None,
                         "pkl_keys": sorted(pkl0)[:40], "pkl_transl_error":
                             float(np.abs(np.asarray(pkl0["transl"]) - stored["transl"][:1]).max()) if pkl0 else None,
                         "selection_kept": sorted(o.name for o in bpy.context.selected_objects) == sel_before,
                         "range_kept": [scene.frame_start, scene.frame_end, scene.frame_current] == range_before}
            # round trips: Blender's own importers must show what Blender showed
            errs = {}
            for kind in ("fbx", "abc"):
                before_objs = set(bpy.data.objects)
                if kind == "fbx":  # Blender's default import options
                    bpy.ops.import_scene.fbx(filepath=str(base.with_suffix(".fbx")))
                else:
                    bpy.ops.wm.alembic_import(filepath=str(base.with_suffix(".abc")), as_background_job=False)
                new = [o for o in bpy.data.objects if o not in before_objs]
                mesh = next((o for o in new if o.type == "MESH"), None)
                e = []
                for f in body["fz_frame_numbers"]:
                    scene.frame_set(int(f))
                    e.append(float(np.abs(world_vertices(mesh) - world_vertices(body)).max()) if mesh else None)
                errs[kind] = {"objects": sorted(o.type for o in new), "errors": e}
                data = [o.data for o in new if o.data is not None]
                bpy.data.batch_remove(new + data)
            out_facts["roundtrip"] = errs
            return out_facts
    except Exception:
        facts["errors"]["child"] = traceback.format_exc()
    finally:
        disable_extension(addon_utils, facts)
        facts["unregistered"] = {
            "classes_left": [n for n in dir(bpy.types) if n.startswith(("FZ_OT_", "FZ_PT_", "FZ_Scene", "FZ_Addon"))],
            "scene_pointer_left": hasattr(bpy.types.Scene, "fz_fit"),
            "handlers_left": [h.__name__ for h in bpy.app.handlers.load_pre if "fz" in getattr(h, "__module__", "")],
            "threads_left": [t.name for t in __import__("threading").enumerate() if t.name.startswith("FZ Fit")],
        }
        save()


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--child":
        _child(Path(sys.argv[2]), Path(sys.argv[3]), Path(sys.argv[4]))
    elif len(sys.argv) == 5 and sys.argv[1] == "--child-fit":
        _child_fit(Path(sys.argv[2]), Path(sys.argv[3]), Path(sys.argv[4]))
    elif len(sys.argv) == 6 and sys.argv[1] == "--child-zip":
        _child_zip(Path(sys.argv[2]), Path(sys.argv[3]), Path(sys.argv[4]), Path(sys.argv[5]))
    else:
        import tempfile

        work = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="fz_blender_"))
        result = run_harness(work)
        print(json.dumps(result["facts"], indent=1))
        print("returncode:", result["returncode"], "seconds: %.1f" % result["seconds"], "work:", work)
        if result["returncode"] != 0:
            print(result["stderr"], file=sys.stderr)
