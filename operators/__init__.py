"""One module per user action. ``CLASSES`` lists the operator classes to register, in order.

Operators: ids ``fz.<verb>``, classes ``FZ_OT_<name>``; each has ``poll()``, reports failures with
``self.report({'ERROR'}, ...)`` and builds through ``fz_blender_addon.convert.Builder`` so that a
failure leaves nothing behind. Long ones (fits, regions, the figure) run through
``job_operator.JobOperator``: modal with progress and Esc in the interface, synchronous in
background mode.
"""
from . import export_result, fit, import_capture, import_frame, import_scene, regions, render_figure  # noqa: F401

CLASSES = (
    *import_capture.CLASSES,
    import_scene.FZ_OT_import_scene,
    import_frame.FZ_OT_import_frame,
    *fit.CLASSES,
    *regions.CLASSES,
    *render_figure.CLASSES,
    *export_result.CLASSES,
)
