"""Synthetic PROX-like data with ground truth: procedural rooms, posed Anny bodies, a
Kinect-v2-like capture by ray casting, OpenPose-like keypoints. Entry: ``generate.generate``."""
