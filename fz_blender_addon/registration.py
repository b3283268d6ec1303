"""Registers every Blender class of the extension, in order, and unregisters them in reverse."""
from __future__ import annotations

_registered: list = []


def classes():
    """Every class to register, dependencies first (filled in as the glue grows)."""
    return []


def register():
    import bpy

    for cls in classes():
        bpy.utils.register_class(cls)
        _registered.append(cls)


def unregister():
    import bpy

    while _registered:
        bpy.utils.unregister_class(_registered.pop())
