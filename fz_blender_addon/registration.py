"""Registers every Blender class of the extension, in order, and unregisters them in reverse.

Order: property groups, preferences, operators, panels (parents before children); then the
scene settings pointer (``scene.fz_fit``) and a load handler that stops a running fit when a
file is loaded. A failure part-way unregisters what was registered; unregistering first stops
a running fit and waits for its thread.
"""
from __future__ import annotations

import os

_registered: list = []
_state = {"scene_pointer": False, "handlers": False}


def _on_load_pre(*_args):
    """A file is being loaded: the running job's scene goes away, so stop it."""
    from .jobs import cancel_all

    cancel_all()


_on_load_pre._bpy_persistent = True  # what @bpy.app.handlers.persistent sets: survive file loads


def classes():
    """Every class to register, dependencies first."""
    from ..operators import CLASSES as OPERATOR_CLASSES
    from . import panels, preferences, properties

    return [*properties.CLASSES, *preferences.CLASSES, *OPERATOR_CLASSES, *panels.CLASSES]


def _use_extension_cache() -> None:
    """Point the engine's cache at the extension's user folder (unless $FZ_CACHE_DIR says otherwise)."""
    if os.environ.get("FZ_CACHE_DIR"):
        return
    import bpy

    from ..core.paths import set_cache_dir
    from .preferences import ADDON_PACKAGE

    try:
        path = bpy.utils.extension_path_user(ADDON_PACKAGE, path="cache", create=True)
    except (ValueError, RuntimeError, OSError):  # not installed as an extension: keep the default
        return
    set_cache_dir(path)


def register():
    import bpy

    from . import properties

    try:
        for cls in classes():
            bpy.utils.register_class(cls)
            _registered.append(cls)
        properties.register_scene_pointer()
        _state["scene_pointer"] = True
        bpy.app.handlers.load_pre.append(_on_load_pre)
        _state["handlers"] = True
        _use_extension_cache()
    except Exception:
        unregister()
        raise


def unregister():
    import bpy

    from . import properties
    from .jobs import cancel_all

    cancel_all(wait=30.0)  # an engine thread must not outlive the extension
    if _state["handlers"]:
        if _on_load_pre in bpy.app.handlers.load_pre:
            bpy.app.handlers.load_pre.remove(_on_load_pre)
        _state["handlers"] = False
    if _state["scene_pointer"]:
        properties.unregister_scene_pointer()
        _state["scene_pointer"] = False
    while _registered:
        bpy.utils.unregister_class(_registered.pop())
