"""Which of a frame's 2D keypoints are left and which right (docs/method.md, section D: mirrored labels).

A 2D detector often exchanges a person's left and right, most of all on back views: the labelled
keypoints then look like a body facing the camera, and a fit that trusts them turns the body
180 degrees, which the depth alone rarely undoes. So a cold frame also races starts fitted to
the keypoints with left and right exchanged ("mirrored labels"), and the method's whole energy
chooses; a warm frame takes the labels that agree with the previous fit's body.

A detector also swaps one limb pair alone (the two legs, or the two arms) while the rest of
the person keeps its labels. A warm frame therefore also asks, limb pair by limb pair, whether
the previous fit's body matches that pair clearly better exchanged (``limbs_to_swap``), and
exchanges those pairs on top of the labelling (``FrameContext.limb_swaps``). A body fitted to a
pair swapped alone holds that pair crossed over its midline (``crossed_limbs``), which is how a
cold frame, with no previous body to ask, finds such a swap.

The frame context holds the keypoints as detected (``FrameContext.keypoints_detected``) and the
ones the terms read (``FrameContext.keypoints``: those, or them mirrored, as
``FrameContext.labels_mirrored`` says, with the pairs of ``FrameContext.limb_swaps`` exchanged).
Keypoints are (25, 3) (x, y, confidence), colour pixels.
"""
from __future__ import annotations

from contextlib import contextmanager

import numpy as np
import torch

from ..body.base import BODY25_MIRROR, BODY25_NAMES

# The limb pairs a detector swaps on their own: the arms below the shoulders, the legs below the hips.
LIMBS = {"arms": ("elbow", "wrist"), "legs": ("knee", "ankle", "big_toe", "small_toe", "heel")}


# The BODY_25 parts of a limb pair that ``crossed_limbs`` reads: the root pair that spans the
# body's width, and the far ends.
_LIMB_SPAN = {"arms": ("shoulder", ("elbow", "wrist")), "legs": ("hip", ("knee", "ankle"))}


def crossed_limbs(body25, ratio: float) -> tuple[str, ...]:
    """The limb pairs (``LIMBS``) of a body whose far ends cross over its midline.

    body25: (25, 3) BODY_25 joints, metres, any frame. A pair is crossed when each far end (the
    elbow and the wrist; the knee and the ankle) of its left side lies less than ``ratio`` times
    the root width (shoulder to shoulder; hip to hip) to the body's left of its right twin,
    measured along the root's right-to-left axis. On the used benchmark sets, fits within 80 mm
    of the truth were all at 0.96 root widths or more, folded arms and crossed ankles included
    (one end stays on its side); fits to a detector's swapped pair went down to -2.7."""
    b = np.asarray(body25, np.float64)
    out = []
    for limb, (root, ends) in _LIMB_SPAN.items():
        axis = b[BODY25_NAMES.index(f"left_{root}")] - b[BODY25_NAMES.index(f"right_{root}")]
        width = float(np.linalg.norm(axis))
        if width <= 0 or not np.isfinite(width):
            continue
        axis /= width
        apart = [float((b[BODY25_NAMES.index(f"left_{e}")] - b[BODY25_NAMES.index(f"right_{e}")]) @ axis)
                 for e in ends]
        if max(apart) < ratio * width:
            out.append(limb)
    return tuple(out)


def mirror_keypoints(keypoints: torch.Tensor) -> torch.Tensor:
    """(25, 3) keypoints with every left and right label exchanged (the midline ones kept)."""
    return keypoints[BODY25_MIRROR].clone()


def limb_index(limb: str) -> tuple[list[int], list[int]]:
    """The BODY_25 indices of a limb pair (``LIMBS``): (left ones, right ones), part by part."""
    return ([BODY25_NAMES.index(f"left_{p}") for p in LIMBS[limb]],
            [BODY25_NAMES.index(f"right_{p}") for p in LIMBS[limb]])


def swap_limbs(keypoints: torch.Tensor, limbs) -> torch.Tensor:
    """(25, 3) keypoints with the left and right labels of each limb pair in ``limbs`` exchanged."""
    idx = list(range(len(BODY25_NAMES)))
    for limb in limbs:
        left, right = limb_index(limb)
        for a, b in zip(left, right):
            idx[a], idx[b] = b, a
    return keypoints[idx].clone()


def set_labels(ctx, mirrored: bool) -> None:
    """Make ``ctx.keypoints`` the detected keypoints (``mirrored`` False) or them mirrored, with
    the limb pairs of ``ctx.limb_swaps`` exchanged on top."""
    detected = ctx.keypoints_detected
    if detected is None:
        return
    kp = mirror_keypoints(detected) if mirrored else detected
    ctx.keypoints = swap_limbs(kp, ctx.limb_swaps) if ctx.limb_swaps else kp
    ctx.labels_mirrored = bool(mirrored)


@contextmanager
def labels(ctx, mirrored: bool):
    """``set_labels(ctx, mirrored)`` inside the block, the labels before it afterwards."""
    before = ctx.labels_mirrored
    set_labels(ctx, mirrored)
    try:
        yield
    finally:
        set_labels(ctx, before)


def keypoint_error_px(pred_px: torch.Tensor, keypoints: torch.Tensor, min_conf: float = 0.3,
                      reduce=torch.mean, min_count: int = 3) -> float:
    """``reduce`` (mean, or median) of the pixel distances between a body's projected joints
    ``pred_px`` (K, 2) and the ``keypoints`` (K, 3) at least ``min_conf`` confident; inf when
    fewer than ``min_count`` are."""
    ok = keypoints[:, 2] >= min_conf
    if int(ok.sum()) < min_count:
        return float("inf")
    return float(reduce((pred_px[ok] - keypoints[ok, :2]).norm(dim=-1)))


def previous_body_prefers_mirrored(pred_px: torch.Tensor, detected: torch.Tensor, ratio: float) -> bool:
    """Whether the previous fit's body, projected (``pred_px`` (25, 2)), matches the ``detected``
    keypoints mirrored clearly better than as detected: their mean error is below ``ratio`` times
    the detected labels' (a side view, whose left and right overlap in 2D, keeps the labels)."""
    as_detected = keypoint_error_px(pred_px, detected)
    mirrored = keypoint_error_px(pred_px, mirror_keypoints(detected))
    return bool(mirrored < ratio * as_detected)


def limbs_to_swap(pred_px: torch.Tensor, keypoints: torch.Tensor, ratio: float, min_conf: float = 0.3) -> tuple[str, ...]:
    """The limb pairs (``LIMBS``) whose ``keypoints`` (25, 3) the previous fit's body, projected
    (``pred_px`` (25, 2)), matches clearly better exchanged: the mean error of the pair's
    confident keypoints (at least two) is below ``ratio`` times their error as labelled. A limb
    pair that overlaps in 2D (the legs of a side view) keeps its labels."""
    out = []
    for limb in LIMBS:
        left, right = limb_index(limb)
        pred = pred_px[left + right]
        as_labelled = keypoint_error_px(pred, keypoints[left + right], min_conf, min_count=2)
        exchanged = keypoint_error_px(pred, keypoints[right + left], min_conf, min_count=2)
        if np.isfinite(as_labelled) and np.isfinite(exchanged) and exchanged < ratio * as_labelled:
            out.append(limb)
    return tuple(out)
