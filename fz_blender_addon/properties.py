"""Per-scene settings of the extension (``scene.fz_fit``): which dataset, recording, frames, method."""
from __future__ import annotations

import bpy
from bpy.props import EnumProperty, StringProperty

SCENE_ATTR = "fz_fit"  # bpy.types.Scene.<SCENE_ATTR>

# Same names as the command line's ``fz fit --method`` (see contracts.md).
METHOD_ITEMS = [
    ("ours", "Ours", "Free-zone / shadow-volume fit (this project's method)"),
    ("prox-d", "PROX-D", "PROX with depth: contact and penetration terms"),
    ("smplify-d", "SMPLify-D", "SMPLify with a depth term, no scene terms"),
]


def _recording_search(self, context, edit_text):
    """Recording names of the dataset at ``data_root`` for the search field ([] when unreadable)."""
    from .common import open_dataset_quiet

    ds = open_dataset_quiet(self.data_root)
    if ds is None:
        return []
    try:
        names = ds.recordings()
    except Exception:  # a search field must never raise
        return []
    text = (edit_text or "").lower()
    return [n for n in names if text in n.lower()]


class FZ_SceneProperties(bpy.types.PropertyGroup):
    data_root: StringProperty(
        name="Data root", subtype="DIR_PATH", default="",
        description="Root of a dataset in PROX's layout (recordings/, calibration/, cam2world/, scenes/, keypoints/)")
    recording: StringProperty(
        name="Recording", default="", search=_recording_search,
        description="Recording folder under recordings/, e.g. N3OpenArea_00157_01")
    frames: StringProperty(
        name="Frames", default="0",
        description="Frames of the recording: 0 (the first), start:stop:step over the sorted list "
                    "(e.g. 0:100:30), or frame names separated by commas")
    method: EnumProperty(name="Method", items=METHOD_ITEMS, default="ours",
                         description="Fitting method")


def scene_props(context_or_scene):
    """The ``FZ_SceneProperties`` of a scene (or of ``context.scene``), or None."""
    scene = getattr(context_or_scene, "scene", context_or_scene)
    return getattr(scene, SCENE_ATTR, None) if scene is not None else None


def register_scene_pointer():
    setattr(bpy.types.Scene, SCENE_ATTR, bpy.props.PointerProperty(type=FZ_SceneProperties))


def unregister_scene_pointer():
    if hasattr(bpy.types.Scene, SCENE_ATTR):
        delattr(bpy.types.Scene, SCENE_ATTR)


CLASSES = (FZ_SceneProperties,)
