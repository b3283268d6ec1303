"""Child processes for the distribution tests: Blender work that must run in its own interpreter.

Imports only the standard library and bpy (plus what the extension itself brings), so it runs
in a *fresh* virtual environment that has nothing but the bpy module (``--dist``), as well as
in the development one (``--external``). Like ``blender_harness.py`` it only reports: it writes
a JSON file of facts and asserts nothing, so one run shows every problem at once.

    python -I tests/extension_child.py --dist SETTINGS.json OUT.json
    python tests/extension_child.py --external SETTINGS.json OUT.json

``--dist``: installs a built zip with ``bpy.ops.extensions.package_install_files`` into the
Blender user folder named by ``$BLENDER_USER_RESOURCES`` (the parent makes a fresh one), enables
it, fits one synthetic frame with Fit Body, imports a plain capture with Import Capture (the
built-in MediaPipe detector) and reports where every engine module was imported from. ``--external``: registers the extension from its source folder, sets the preferences'
external engine and reports what Fit Body and the check button do with good and bad interpreters.
"""
from __future__ import annotations

import importlib
import importlib.util
import json
import os
import sys
import time
import traceback
from pathlib import Path

EXTENSION_ID = "fz_blender_addon"
# Engine modules (import names) whose files must come from the extension's wheels.
ENGINE_MODULES = ("torch", "scipy", "trimesh", "cv2", "igl", "embreex", "anny", "roma", "PIL", "yaml",
                  "safetensors", "sympy", "networkx", "mediapipe", "matplotlib", "lzfse", "OpenEXR")


class Facts:
    """A dict saved to ``path`` after every step; ``step(name, fn)`` stores fn's result or traceback."""

    def __init__(self, path: Path):
        self.path = path
        self.data: dict = {"errors": {}, "timings": {}}
        self.t0 = time.monotonic()

    def save(self) -> None:
        self.data["timings"]["total"] = time.monotonic() - self.t0
        self.path.write_text(json.dumps(self.data, indent=1, default=str))

    def step(self, name: str, fn):
        t0 = time.monotonic()
        try:
            self.data[name] = fn()
        except Exception:
            self.data["errors"][name] = traceback.format_exc()
        self.data["timings"][name] = time.monotonic() - t0
        self.save()
        return self.data.get(name)


def call(op, **kwargs) -> dict:
    """Run an operator: {'result', 'error'} (bpy raises RuntimeError carrying the ERROR reports)."""
    try:
        return {"result": sorted(op(**kwargs)), "error": None}
    except RuntimeError as e:
        return {"result": None, "error": str(e)}


def set_scene(scene, settings: dict) -> None:
    p = scene.fz_fit
    p.data_root, p.recording, p.frames, p.method = settings["data_root"], settings["recording"], "0", "fz-tsv"
    p.overrides = "; ".join(settings["overrides"])
    p.results_root = settings.get("results_root", "")
    scene.frame_set(1)


def body_facts(bpy, settings: dict) -> dict:
    name = f"fz-tsv {settings['recording']} frame 1"  # Fit Body on Blender frame 1
    body = bpy.data.objects.get(name)
    rig = body.parent if body is not None else None
    return {"name": name, "exists": body is not None, "type": body.type if body else None,
            "vertices": len(body.data.vertices) if body is not None and body.type == "MESH" else 0,
            "in_scene": body is not None and body.name in bpy.context.scene.objects,
            "rig_type": rig.type if rig is not None else None,
            "frames": list(body.get("fz_frames", [])) if body is not None else []}


# -- --dist: the built zip in a fresh Blender ------------------------------------------------------
def _module_files(module_prefix: str) -> dict:
    out = {}
    for name in ENGINE_MODULES:
        try:
            out[name] = getattr(importlib.import_module(name), "__file__", None)
        except Exception as e:  # reported, not raised: the parent says which one is missing
            out[name] = f"ERROR {type(e).__name__}: {e}"
    out["numpy"] = importlib.import_module("numpy").__file__
    out["core"] = sys.modules[f"{module_prefix}.core"].__file__
    return out


def run_dist(settings: dict, out: Path) -> None:
    facts = Facts(out)
    f = facts.data
    f["env"] = {k: os.environ.get(k) for k in ("BLENDER_USER_RESOURCES", "HOME", "FZ_CACHE_DIR", "PYTHONPATH")}
    f["python"] = sys.executable
    t0 = time.monotonic()
    import bpy  # noqa: I001 - bpy first: it puts Blender's own modules (addon_utils) on the path
    import addon_utils

    f["timings"]["import_bpy"] = time.monotonic() - t0
    f["blender"] = bpy.app.version_string
    module = f"bl_ext.user_default.{EXTENSION_ID}"
    # before the install: none of the engine's dependencies is importable (a clean environment)
    f["before"] = {name: importlib.util.find_spec(name) is not None for name in ENGINE_MODULES + ("warp",)}
    try:
        f["install"] = facts.step("install_call", lambda: call(bpy.ops.extensions.package_install_files,
                                                               filepath=settings["zip"], repo="user_default",
                                                               enable_on_install=True))
        f["enabled"] = module in bpy.context.preferences.addons
        facts.save()

        def fit():
            set_scene(bpy.context.scene, settings)
            t = time.monotonic()
            res = call(bpy.ops.fz.fit_body)
            res["seconds"] = time.monotonic() - t
            res["body"] = body_facts(bpy, settings)
            return res
        facts.step("fit", fit)

        def capture():  # Import Capture with the built-in detector, from the zip's wheels
            c = settings["capture"]
            t = time.monotonic()
            res = call(bpy.ops.fz.import_capture, directory=c["source"], output=c["out"], scene_mode="none")
            res["seconds"] = time.monotonic() - t
            out_dir = Path(c["out"])
            report = out_dir / "capture.json"
            res["report"] = json.loads(report.read_text()) if report.is_file() else None
            res["keypoints"] = {p.name: json.loads(p.read_text())
                                for p in sorted((out_dir / "keypoints").rglob("*_keypoints.json"))}
            return res
        if settings.get("capture"):
            facts.step("capture", capture)

        def where():
            paths = sys.modules[f"{module}.core.paths"]
            cache = paths.cache_dir()
            anny = cache / "anny"
            return {"files": _module_files(module), "sys_path": list(sys.path),
                    "warp_importable": importlib.util.find_spec("warp") is not None,
                    "warp_loaded": "warp" in sys.modules,
                    "cache_dir": str(cache),
                    "extension_user_dir": bpy.utils.extension_path_user(module, create=False),
                    "anny_cache_files": sum(1 for p in anny.rglob("*") if p.is_file()) if anny.is_dir() else 0,
                    "anny_cache_bytes": sum(p.stat().st_size for p in anny.rglob("*") if p.is_file())
                    if anny.is_dir() else 0,
                    "home_cache": (Path.home() / ".cache" / "fz_fit").exists()}
        facts.step("where", where)
    except Exception:
        f["errors"]["child"] = traceback.format_exc()
    finally:
        _finish(addon_utils, bpy, module, f, facts)


# -- --external: the preferences' external engine -------------------------------------------------
def _register_from_source(bpy, addon_utils, source: Path, work: Path) -> str:
    """Register the extension from its source folder as Blender installs it (a user repository
    whose folder links to the source); returns the module name."""
    repo = work / "repo"
    repo.mkdir(parents=True, exist_ok=True)
    link = repo / EXTENSION_ID
    if not link.exists():
        link.symlink_to(source, target_is_directory=True)
    bpy.context.preferences.extensions.repos.new(name="dev", module="dev", custom_directory=str(repo), source="USER")
    module = f"bl_ext.dev.{EXTENSION_ID}"
    addon_utils.enable(module, default_set=True)
    return module


def _counts(bpy) -> dict:
    return {"objects": len(bpy.data.objects), "meshes": len(bpy.data.meshes), "armatures": len(bpy.data.armatures),
            "actions": len(bpy.data.actions), "collections": len(bpy.data.collections)}


def run_external(settings: dict, out: Path) -> None:
    facts = Facts(out)
    f = facts.data
    import bpy  # noqa: I001
    import addon_utils

    module = _register_from_source(bpy, addon_utils, Path(settings["source"]), Path(settings["work"]))
    try:
        prefs = bpy.context.preferences.addons[module].preferences
        batch = sys.modules.get(f"{module}.core.fit.batch") or importlib.import_module(f"{module}.core.fit.batch")
        in_process_calls = []
        real = batch.fit_recording

        def spy(*args, **kwargs):  # the in-process fit loop must not run when the external engine is set
            in_process_calls.append(args[1] if len(args) > 1 else kwargs.get("recording"))
            return real(*args, **kwargs)
        batch.fit_recording = spy
        scene = bpy.context.scene

        def failing(python: str) -> dict:
            prefs.external_python = python
            before = _counts(bpy)
            res = {"check": call(bpy.ops.fz.check_external_engine), "fit": call(bpy.ops.fz.fit_body)}
            res["left_behind"] = {k: v for k, v in _counts(bpy).items() if v != before[k]}
            return res

        set_scene(scene, settings)
        f["bad"] = {}
        for case, python in settings["bad_pythons"].items():
            f["bad"][case] = facts.step(f"bad_{case}", lambda python=python: failing(python))

        def good():
            prefs.external_python = settings["python"]
            check = call(bpy.ops.fz.check_external_engine)
            set_scene(scene, {**settings, "results_root": settings["results_root"]})
            in_process_calls.clear()
            t = time.monotonic()
            res = call(bpy.ops.fz.fit_body)
            return {"check": check, "fit": res, "seconds": time.monotonic() - t, "body": body_facts(bpy, settings),
                    "in_process_calls": list(in_process_calls)}
        facts.step("good", good)

        def in_process():  # the same fit without the preference: in-process, for comparison
            prefs.external_python = ""
            for obj in [o for o in bpy.data.objects if o.get("fz_kind")]:
                bpy.data.objects.remove(obj)
            set_scene(scene, {**settings, "results_root": ""})
            in_process_calls.clear()
            res = call(bpy.ops.fz.fit_body)
            return {"fit": res, "in_process_calls": list(in_process_calls), "body": body_facts(bpy, settings)}
        facts.step("in_process", in_process)
        batch.fit_recording = real
    except Exception:
        f["errors"]["child"] = traceback.format_exc()
    finally:
        _finish(addon_utils, bpy, module, f, facts)


def _finish(addon_utils, bpy, module, f, facts) -> None:
    """Disable the extension, record the classes it left registered, save the facts."""
    try:
        addon_utils.disable(module, default_set=True)
    except Exception:
        f["errors"]["disable"] = traceback.format_exc()
    f["classes_left"] = [n for n in dir(bpy.types) if n.startswith(("FZ_OT_", "FZ_PT_"))]
    facts.save()


if __name__ == "__main__":
    if len(sys.argv) != 4 or sys.argv[1] not in ("--dist", "--external"):
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    _settings = json.loads(Path(sys.argv[2]).read_text())
    (run_dist if sys.argv[1] == "--dist" else run_external)(_settings, Path(sys.argv[3]))
