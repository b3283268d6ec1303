"""One module per user action. ``CLASSES`` lists the operator classes to register, in order.

Operators: ids ``fz.<verb>``, classes ``FZ_OT_<name>``; each has ``poll()``, reports failures with
``self.report({'ERROR'}, ...)`` and builds through ``fz_blender_addon.convert.Builder`` so that a
failure leaves nothing behind.
"""
from . import import_frame, import_scene

CLASSES = (
    import_scene.FZ_OT_import_scene,
    import_frame.FZ_OT_import_frame,
)
