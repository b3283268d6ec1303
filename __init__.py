"""FZ Fit, the Blender extension (the repository root is the extension's source folder).

Installed, this package is ``bl_ext.<repo>.fz_blender_addon``; everything inside uses relative
imports. The engine (``core``) never imports bpy; the Blender glue lives in
``fz_blender_addon`` (registration, properties, panels, preferences) and ``operators``.
"""


def register():
    from .fz_blender_addon import registration

    registration.register()


def unregister():
    from .fz_blender_addon import registration

    registration.unregister()
