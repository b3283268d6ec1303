"""Per-scene settings of the extension (``scene.fz_fit``): which dataset, recording, frames, method."""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from ..core.fit.config import METHODS  # the engine's list (stdlib only: cheap to import here)

SCENE_ATTR = "fz_fit"  # bpy.types.Scene.<SCENE_ATTR>

# Labels of the methods the engine fits, for the interface; the ids are ``fz fit --method``'s.
METHOD_LABELS = {
    "fz-tsv": ("FZ-TSV", "Free zone + truncated shadow volume, matched on the body's volume (the paper's method)"),
    "prox-d": ("PROX-D", "PROX with depth: contact and penetration terms"),
    "smplify-d": ("SMPLify-D", "SMPLify with a depth term, no scene terms"),
}


def method_items(methods=METHODS) -> list[tuple[str, str, str]]:
    """EnumProperty items of every method the engine knows (``core.fit.config.METHODS``), the
    main three first; others (ablations) labelled by their id."""
    first = [m for m in METHOD_LABELS if m in methods]
    return [(m, *METHOD_LABELS.get(m, (m, f"The engine's method {m} (as `fz fit --method {m}`)")))
            for m in [*first, *(m for m in methods if m not in first)]]


METHOD_ITEMS = method_items()


def _recording_search(self, context, edit_text):
    """Recording names of the dataset at ``data_root`` for the search field ([] when unreadable)."""
    from .datasets import open_dataset_quiet

    ds = open_dataset_quiet(self.data_root)
    if ds is None:
        return []
    try:
        names = ds.recordings()
    except Exception:  # a search field must never raise
        return []
    text = (edit_text or "").lower()
    return [n for n in names if text in n.lower()]


REGION_KINDS = {"show_free_zone": "free_zone", "show_shadow_volume": "shadow_volume"}


def apply_region_visibility(scene, props=None) -> None:
    """Show or hide the scene's region point objects (``fz.compute_regions``) as the panel's
    checkboxes say (viewport and render), and draw them at the panel's point size (their
    points modifier is keyed per frame, ``convert.key_visible_at``)."""
    from .convert import set_points_radius

    props = props if props is not None else scene_props(scene)
    if props is None:
        return
    for attr, kind in REGION_KINDS.items():
        hidden = not getattr(props, attr)
        for obj in scene.objects:
            if obj.get("fz_kind") == kind:
                obj.hide_viewport = hidden
                obj.hide_render = hidden
                set_points_radius(obj, props.region_point_size)


def _visibility_update(self, context):
    scene = self.id_data if isinstance(self.id_data, bpy.types.Scene) else context.scene
    apply_region_visibility(scene, self)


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
    method: EnumProperty(name="Method", items=METHOD_ITEMS, default="fz-tsv",
                         description="Fitting method")
    # -- fitting (advanced) --
    results_root: StringProperty(
        name="Results root", subtype="DIR_PATH", default="",
        description="Also write every fit in PROX's layout under <root>/<method>/<recording>/ "
                    "(the layout `fz fit` writes and `fz eval` reads); empty: keep fits in Blender only")
    overrides: StringProperty(
        name="Config overrides", default="",
        description="Method config changes, key=value separated by ';' (as `fz fit --set`), e.g. "
                    "optim.max_outer=1; init.max_iter=5. Keys of tables a method lacks are ignored for it")
    compare_offset: FloatProperty(
        name="Offset", default=0.0, min=0.0, soft_max=3.0, subtype="DISTANCE", unit="LENGTH",
        description="Compare Methods: distance between the bodies along the camera's x axis; 0 overlays them")
    # -- regions --
    show_free_zone: BoolProperty(name="Free zone", default=True, update=_visibility_update,
                                 description="Show the free-zone points (viewport and render)")
    show_shadow_volume: BoolProperty(name="Shadow volume", default=True, update=_visibility_update,
                                     description="Show the truncated shadow-volume points (viewport and render)")
    region_points: IntProperty(
        name="Points shown", default=3000, min=100, soft_max=50000,
        description="Compute Regions: at most this many points of each region are shown (picked at random); "
                    "the counts computed are on the objects (fz_points)")
    region_point_size: FloatProperty(
        name="Point size", default=0.006, min=0.0005, soft_max=0.05, subtype="DISTANCE", unit="LENGTH",
        update=_visibility_update, description="Radius of the region points (viewport and render)")
    # -- output --
    figure_path: StringProperty(
        name="Figure", subtype="FILE_PATH", default="//fz_figure.png",
        description="Where Render Figure saves its PNG (// = next to the .blend; ~/fz_fit_output/ until it is saved)")
    figure_cell_width: IntProperty(name="Cell width", default=320, min=64, max=1920,
                                   description="Render Figure: width of each cell in pixels")
    figure_samples: IntProperty(name="Samples", default=16, min=1, max=4096,
                                description="Render Figure: Cycles samples per cell")
    figure_regions: BoolProperty(name="Regions in figure", default=False,
                                 description="Render Figure: the frame's free zone and shadow volume in the side views")
    export_dir: StringProperty(
        name="Export folder", subtype="DIR_PATH", default="//fz_export/",
        description="Where Export Result writes a folder per body: FBX, glTF, Alembic, PROX pkl results, the "
                    "parameters (.npz) (// = next to the .blend; ~/fz_fit_output/ until it is saved)")
    export_fbx: BoolProperty(name="FBX", default=True, description="Export Result: armature + mesh + animation (FBX)")
    export_gltf: BoolProperty(name="glTF", default=False, description="Export Result: armature + mesh + animation (.glb)")
    export_abc: BoolProperty(name="Alembic", default=True, description="Export Result: the deformed mesh per frame")
    export_pkl: BoolProperty(name="PROX pkl", default=True, description="Export Result: PROX-layout results per frame")
    export_npz: BoolProperty(name="npz", default=True, description="Export Result: the fitted parameters per frame")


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
