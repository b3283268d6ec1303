"""SMPL-X skeleton facts: joint names, kinematic tree, keypoint vertices, BODY_25 mapping.

Everything here is plain data about the SMPL-X topology (10475 vertices, 55 joints); the
numbers are the published ones used by the ``smplx`` package and by SMPLify-X / PROX.

Rows of ``SMPLXBody``'s ``BodyOutput.joints`` (``JOINT_NAMES``, 76 rows):

* 0-54: the 55 skeleton joints (pelvis, 21 body joints, jaw, 2 eyes, 2 x 15 finger joints);
* 55-75: 21 points read directly off mesh vertices (``KEYPOINT_VERTICES``): nose, eyes, ears,
  big/small toes, heels and the ten finger tips.
"""
from __future__ import annotations

from .base import BODY25_NAMES

NUM_VERTICES = 10475
NUM_FACES = 20908
NUM_JOINTS = 55

# The 21 body joints driven by ``body_pose`` (skeleton rows 1..21, pelvis excluded).
BODY_JOINT_NAMES = [
    "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist",
]

_FINGERS = ("index", "middle", "pinky", "ring", "thumb")  # SMPL-X (MANO) finger order


def _hand_joint_names(side: str) -> list[str]:
    """The 15 finger joints of one hand, in SMPL-X order (``side`` = ``left``/``right``)."""
    return [f"{side}_{finger}{k}" for finger in _FINGERS for k in (1, 2, 3)]


SKELETON_NAMES = (
    ["pelvis"] + BODY_JOINT_NAMES
    + ["jaw", "left_eye_smplhf", "right_eye_smplhf"]
    + _hand_joint_names("left") + _hand_joint_names("right")
)

# Parent of every skeleton joint (-1 for the root), as in the SMPL-X ``kintree_table``.
SMPLX_PARENTS = [
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19,  # body
    15, 15, 15,                                                                   # jaw, eyes
    20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,                   # left hand
    21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53,                   # right hand
]

# Extra keypoints read off single vertices of the SMPL-X mesh (``smplx`` vertex_ids['smplx']),
# in the order they are appended after the skeleton joints.
KEYPOINT_VERTICES = {
    "nose": 9120, "right_eye": 9929, "left_eye": 9448, "right_ear": 616, "left_ear": 6,
    "left_big_toe": 5770, "left_small_toe": 5780, "left_heel": 8846,
    "right_big_toe": 8463, "right_small_toe": 8474, "right_heel": 8635,
    "left_thumb": 5361, "left_index": 4933, "left_middle": 5058, "left_ring": 5169,
    "left_pinky": 5286,
    "right_thumb": 8079, "right_index": 7669, "right_middle": 7794, "right_ring": 7905,
    "right_pinky": 8022,
}

JOINT_NAMES = SKELETON_NAMES + list(KEYPOINT_VERTICES)

# BODY_25 keypoint -> row of JOINT_NAMES (SMPLify-X ``smpl_to_openpose``, smplx, coco25).
# OpenPose's mid-hip is the SMPL-X pelvis; every other name is shared.
_BODY25_SOURCE = {"mid_hip": "pelvis"}
BODY25_FROM_JOINTS = [JOINT_NAMES.index(_BODY25_SOURCE.get(n, n)) for n in BODY25_NAMES]

# Landmark count of the static face landmarks stored in SMPL-X files (lmk_faces_idx).
NUM_FACE_LANDMARKS = 51
