"""Your own RGB-D capture in: a plain folder (colour, depth, intrinsics) turned into a PROX-layout
recording, with keypoints, person mask and room computed from the capture (``fz capture import``)."""
