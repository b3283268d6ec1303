"""FZ Fit engine.

Everything under ``core`` is plain Python + numpy + torch (+ trimesh, scipy, opencv): it never
imports ``bpy`` and uses relative imports only, so the same files run in the ``fz`` command line,
in the tests and inside Blender (where the package is ``bl_ext.<repo>.fz_blender_addon.core``).

Frames and units used throughout (docs/engine.md, "Conventions: frames and units"):

* camera frame: the Kinect colour camera, OpenCV convention (x right, y down, z forward), metres;
* world frame: the scene's frame given by ``cam2world`` (z up for PROX scenes), metres;
* body canonical frame: every body model is expressed with y up, +z forward (the way the body
  faces) and +x the body's left side, the SMPL-X convention.
"""

__version__ = "0.1.0"
