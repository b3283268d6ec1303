"""The extension's preferences (Edit > Preferences > Add-ons > FZ Fit): body model, quality, and
the optional external engine (a Python interpreter the fits run in, with a check button). The
bundled engine runs on the CPU; a GPU is used through an external engine with a CUDA build of torch.

Only Blender glue: the values are handed to the engine by the operators that need them.
"""
from __future__ import annotations

import bpy
from bpy.props import EnumProperty, StringProperty

# The extension's top package (``bl_ext.<repo>.fz_blender_addon`` once installed), computed from
# this sub-package's name: never hard-coded.
ADDON_PACKAGE = __package__.rsplit(".", 1)[0]

BODY_MODEL_ITEMS = [
    ("anny", "Anny", "Anny body model (default; ships with the extension, no licence files needed)"),
    ("smplx", "SMPL-X", "SMPL-X body model, from your own SMPLX_*.npz files (licence from smpl-x.is.tue.mpg.de)"),
]
QUALITY_ITEMS = [
    ("fast", "Fast", "Fewer iterations and samples: a quick look"),
    ("balanced", "Balanced", "The default trade-off between time and accuracy"),
    ("best", "Best", "More iterations and samples: slowest, most accurate"),
]


class FZ_AddonPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE

    body_model: EnumProperty(name="Body model", items=BODY_MODEL_ITEMS, default="anny",
                             description="Which body model the fits use")
    smplx_model_dir: StringProperty(
        name="SMPL-X folder", subtype="DIR_PATH", default="",
        description="Folder holding the SMPL-X model files (SMPLX_NEUTRAL.npz, ...), or one of the files")
    quality: EnumProperty(name="Quality", items=QUALITY_ITEMS, default="balanced",
                          description="Preset trading fitting time for accuracy")
    external_python: StringProperty(
        name="External engine", subtype="FILE_PATH", default="",
        description="Optional: a Python 3.11+ interpreter that has the engine's dependencies (for example a CUDA "
                    "build of torch). Fits then run in it as a separate process. Empty: the engine bundled "
                    "with the extension")

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "body_model")
        row = layout.row()
        row.enabled = self.body_model == "smplx"
        row.prop(self, "smplx_model_dir")
        if self.body_model == "smplx" and not self.smplx_model_dir:
            layout.label(text="Set the folder of your SMPL-X model files", icon="ERROR")
        layout.prop(self, "quality")
        box = layout.box()
        box.label(text="External engine (optional)")
        box.prop(self, "external_python", text="Python")
        row = box.row()
        row.enabled = bool(self.external_python.strip())
        row.operator("fz.check_external_engine", icon="CHECKMARK")
        if not self.external_python.strip():
            box.label(text="Empty: fits run in Blender with the bundled engine", icon="INFO")


def get_preferences(context=None) -> FZ_AddonPreferences | None:
    """The extension's preferences, or None when the extension is not enabled."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon is not None else None


def body_model_request(prefs) -> tuple[str, dict]:
    """(name, keyword arguments) for ``core.body.load_body_model`` from the preferences."""
    if prefs is None or prefs.body_model == "anny":
        return "anny", {}
    return "smplx", {"model_path": bpy.path.abspath(prefs.smplx_model_dir)}


def external_python(prefs) -> str:
    """The external engine's interpreter path from the preferences ('' when unset)."""
    text = getattr(prefs, "external_python", "") if prefs is not None else ""
    return bpy.path.abspath(text.strip()) if text and text.strip() else ""


class FZ_OT_check_external_engine(bpy.types.Operator):
    """Check that the external engine runs and has torch and the engine's other dependencies"""

    bl_idname = "fz.check_external_engine"
    bl_label = "Check External Engine"
    bl_options = {"INTERNAL"}

    def execute(self, context):
        from . import common

        def work():
            from .external import check_python

            info = check_python(external_python(get_preferences(context)) or "")
            self.report({"INFO"}, f"External engine {info['executable']}: Python "
                                  f"{'.'.join(str(v) for v in info['version'])}, torch {info['torch']}, "
                                  f"CUDA {'available' if info.get('cuda') else 'not available'}")
            return {"FINISHED"}
        return common.run_reporting(self, work)


CLASSES = (FZ_AddonPreferences, FZ_OT_check_external_engine)
