"""The extension's preferences (Edit > Preferences > Add-ons > FZ Fit): body model, device, quality.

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
DEVICE_ITEMS = [
    ("cpu", "CPU", "Run the fitting engine on the CPU"),
    ("cuda", "CUDA", "Run the fitting engine on an NVIDIA GPU (needs a CUDA build of torch)"),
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
    device: EnumProperty(name="Device", items=DEVICE_ITEMS, default="cpu",
                         description="Where the fitting engine runs")
    quality: EnumProperty(name="Quality", items=QUALITY_ITEMS, default="balanced",
                          description="Preset trading fitting time for accuracy")

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "body_model")
        row = layout.row()
        row.enabled = self.body_model == "smplx"
        row.prop(self, "smplx_model_dir")
        if self.body_model == "smplx" and not self.smplx_model_dir:
            layout.label(text="Set the folder of your SMPL-X model files", icon="ERROR")
        layout.prop(self, "device")
        layout.prop(self, "quality")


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


CLASSES = (FZ_AddonPreferences,)
