"""OpenPose keypoint files (``keypoints/<rec>/<frame>_keypoints.json``).

Coordinates are colour-image pixels (x = column, y = row) of the *mirrored* image, the
frame PROX's keypoints are stored in; the third value of each row is the confidence.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..errors import InputFileError
from .calibration import read_json

# OpenPose BODY_25 limbs (keypoint index pairs), the pairs OpenPose draws.
BODY25_LIMBS = ((1, 8), (1, 2), (1, 5), (2, 3), (3, 4), (5, 6), (6, 7), (8, 9), (9, 10), (10, 11), (8, 12),
                (12, 13), (13, 14), (1, 0), (0, 15), (15, 17), (0, 16), (16, 18), (14, 19), (19, 20), (14, 21),
                (11, 22), (22, 23), (11, 24))
MAX_KEYPOINT_BYTES = 16 * 1024 * 1024  # an OpenPose file of a crowd is a few hundred kB
MIN_CONF = 0.1  # keypoints below this confidence do not count when picking a person
MIN_REACH_PX = 30.0  # the least reach of a person's keypoints over the mask (``mask_cover``)
_PARTS = {  # output name -> (OpenPose key, rows)
    "pose": ("pose_keypoints_2d", 25),
    "hand_left": ("hand_left_keypoints_2d", 21),
    "hand_right": ("hand_right_keypoints_2d", 21),
    "face": ("face_keypoints_2d", 70),
}
_GENDER_KEYS = ("gender_gt", "gender", "gender_pd")  # PROX's files use gender_gt / gender_pd


def _part(person: dict, key: str, rows: int, path: Path, index: int) -> np.ndarray | None:
    """One keypoint array of a person as (rows, 3) float32, or None when absent/empty."""
    raw = person.get(key)
    if raw is None or (hasattr(raw, "__len__") and len(raw) == 0):
        return None
    try:
        arr = np.asarray(raw, dtype=np.float32)
    except (TypeError, ValueError):
        raise InputFileError(path, f"people[{index}].{key} is not a list of numbers") from None
    if arr.size != rows * 3:
        raise InputFileError(path, f"people[{index}].{key} has {arr.size} values, expected {rows * 3} ({rows} x 3)")
    arr = arr.reshape(rows, 3)
    if not np.all(np.isfinite(arr)):
        raise InputFileError(path, f"people[{index}].{key} has non-finite values")
    return arr


def _gender(person: dict) -> str | None:
    for key in _GENDER_KEYS:
        value = person.get(key)
        if isinstance(value, str) and value.strip():
            return value.strip().lower()
    return None


def _parse_person(person, path: Path, index: int) -> dict:
    if not isinstance(person, dict):
        raise InputFileError(path, f"people[{index}] is not a JSON object")
    out: dict[str, Any] = {name: _part(person, key, rows, path, index) for name, (key, rows) in _PARTS.items()}
    if out["pose"] is None:
        raise InputFileError(path, f"people[{index}] has no pose_keypoints_2d")
    out["gender"] = _gender(person)
    return out


def mask_score(pose: np.ndarray, mask: np.ndarray | None) -> int:
    """How many confident (> 0.1) keypoints of a (25, 3) pose fall on the (H, W) bool body
    mask (same mirrored colour-pixel frame)."""
    if mask is None:
        return 0
    conf = pose[:, 2] > MIN_CONF
    xy = np.round(pose[conf, :2]).astype(np.int64)
    h, w = mask.shape
    inside = (xy[:, 0] >= 0) & (xy[:, 0] < w) & (xy[:, 1] >= 0) & (xy[:, 1] < h)
    xy = xy[inside]
    return int(np.count_nonzero(mask[xy[:, 1], xy[:, 0]]))


def mask_cover(pose: np.ndarray, mask: np.ndarray | None, step: int = 4) -> int:
    """How much of the (H, W) bool body mask a (25, 3) pose explains: the mask pixels (counted
    on every ``step``-th row and column) within reach of its confident (> 0.1) keypoints and
    the limbs between them. Reach: 15 % of the larger side of the keypoints' box, at least
    ``MIN_REACH_PX``, so that the hand beyond a wrist and the top of a head above the eyes count.

    A person hidden behind furniture shows a few bits (hands, the top of the head) that few of
    its keypoints land on, and an eroded mask loses those too; the bits still lie near its
    keypoints, and far from those of a person (a poster, a reflection) off the mask."""
    if mask is None:
        return 0
    conf = pose[:, 2] > MIN_CONF
    if not conf.any():
        return 0
    small = np.ascontiguousarray(mask[::step, ::step]).astype(np.uint8)
    xy = pose[conf, :2].astype(np.float64)
    reach = max(0.15 * float(np.ptp(xy, axis=0).max()), MIN_REACH_PX) / step
    canvas = np.zeros_like(small)
    centres = np.round(pose[:, :2] / step).astype(np.int64)
    # cv2 draws at int32 pixel coordinates and clips to the canvas itself; a keypoint far off
    # the image is clamped first so that the conversion cannot overflow
    centres = np.clip(centres, -(1 << 20), 1 << 20)
    radius = max(1, int(round(reach)))
    for i in np.flatnonzero(conf):
        cv2.circle(canvas, (int(centres[i, 0]), int(centres[i, 1])), radius, (1,), -1)
    for a, b in BODY25_LIMBS:
        if conf[a] and conf[b]:
            cv2.line(canvas, tuple(int(c) for c in centres[a]), tuple(int(c) for c in centres[b]), (1,), 2 * radius)
    return int(np.count_nonzero(canvas & small))


def _pick_keys(people: list[dict], mask: np.ndarray | None) -> list[tuple[int, int]]:
    """Per person, what the mask says of it: (``mask_cover``, ``mask_score``)."""
    return [(mask_cover(p["pose"], mask), mask_score(p["pose"], mask)) for p in people]


def pick_person(people: list[dict], mask: np.ndarray | None, keys: list | None = None) -> int:
    """Index of the person who explains most of the body mask (``mask_cover``); ties (no mask,
    or a mask none of them is near) go to the most confident keypoints on the mask
    (``mask_score``), then to the highest mean pose confidence (the first such person if
    still tied). ``keys``: ``_pick_keys(people, mask)`` when the caller has them already."""
    keys = _pick_keys(people, mask) if keys is None else keys
    ranks = [(*k, float(p["pose"][:, 2].mean())) for k, p in zip(keys, people)]
    return max(range(len(people)), key=lambda i: ranks[i])


def read_openpose_json(path, mask: np.ndarray | None = None) -> dict:
    """Read an OpenPose JSON file and pick the person to fit.

    mask: (1080, 1920) bool body mask (mirrored colour image) used to choose among several
    people; without it the most confident person is taken.
    Returns ``{"pose": (25, 3) float32 | None, "hand_left": (21, 3) | None,
    "hand_right": (21, 3) | None, "face": (70, 3) | None, "gender": str | None,
    "num_people": int, "person_index": int | None, "others": list of (25, 3) float32,
    "flags": list[str]}``. ``others``: the poses of the people the mask could not tell from the
    one picked (the same ``mask_cover`` and ``mask_score``: the pick fell to confidence), which a
    fit may weigh against what it knows (``fitting.py``: a warm frame's previous body).
    Flags hold ``no_keypoints`` (nobody detected), ``multiple_people`` and, with ``others``,
    ``ambiguous_person``.
    Raises ``InputFileError`` naming the file when it is missing, malformed, larger than 16 MB,
    nested more than 32 levels deep or holds an integer of more than 40 digits.
    """
    path = Path(path)
    data = read_json(path, max_bytes=MAX_KEYPOINT_BYTES)
    if not isinstance(data, dict) or not isinstance(data.get("people"), list):
        raise InputFileError(path, "not an OpenPose keypoint file (no 'people' list)")
    people = [_parse_person(p, path, i) for i, p in enumerate(data["people"])]
    result: dict[str, Any] = {name: None for name in _PARTS}
    result.update(gender=None, num_people=len(people), person_index=None, others=[], flags=[])
    if not people:
        result["flags"].append("no_keypoints")
        return result
    if len(people) > 1:
        result["flags"].append("multiple_people")
    mask = None if mask is None else np.asarray(mask, dtype=bool)
    keys = _pick_keys(people, mask) if len(people) > 1 else [(0, 0)]
    best = pick_person(people, mask, keys)
    result.update(people[best])
    result["person_index"] = best
    if len(people) > 1:
        result["others"] = [p["pose"] for i, p in enumerate(people) if i != best and keys[i] == keys[best]]
        if result["others"]:
            result["flags"].append("ambiguous_person")
    return result
