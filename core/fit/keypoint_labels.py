"""Which of a frame's 2D keypoints are left and which right (docs/method.md, section D: mirrored labels).

A 2D detector often exchanges a person's left and right, most of all on back views: the labelled
keypoints then look like a body facing the camera, and a fit that trusts them turns the body
180 degrees, which the depth alone rarely undoes. So a cold frame also races starts fitted to
the keypoints with left and right exchanged ("mirrored labels"), and the method's whole energy
chooses; a warm frame takes the labels that agree with the previous fit's body.

The frame context holds the keypoints as detected (``FrameContext.keypoints_detected``) and the
ones the terms read (``FrameContext.keypoints``: those, or them mirrored, as
``FrameContext.labels_mirrored`` says). Keypoints are (25, 3) (x, y, confidence), colour pixels.
"""
from __future__ import annotations

from contextlib import contextmanager

import torch

from ..body.base import BODY25_MIRROR


def mirror_keypoints(keypoints: torch.Tensor) -> torch.Tensor:
    """(25, 3) keypoints with every left and right label exchanged (the midline ones kept)."""
    return keypoints[BODY25_MIRROR].clone()


def set_labels(ctx, mirrored: bool) -> None:
    """Make ``ctx.keypoints`` the detected keypoints (``mirrored`` False) or them mirrored."""
    detected = ctx.keypoints_detected
    if detected is None:
        return
    ctx.keypoints = mirror_keypoints(detected) if mirrored else detected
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
                      reduce=torch.mean) -> float:
    """``reduce`` (mean, or median) of the pixel distances between a body's projected BODY_25
    joints ``pred_px`` (25, 2) and the ``keypoints`` at least ``min_conf`` confident; inf when
    fewer than three are."""
    ok = keypoints[:, 2] >= min_conf
    if int(ok.sum()) < 3:
        return float("inf")
    return float(reduce((pred_px[ok] - keypoints[ok, :2]).norm(dim=-1)))


def previous_body_prefers_mirrored(pred_px: torch.Tensor, detected: torch.Tensor, ratio: float) -> bool:
    """Whether the previous fit's body, projected (``pred_px`` (25, 2)), matches the ``detected``
    keypoints mirrored clearly better than as detected: their mean error is below ``ratio`` times
    the detected labels' (a side view, whose left and right overlap in 2D, keeps the labels)."""
    as_detected = keypoint_error_px(pred_px, detected)
    mirrored = keypoint_error_px(pred_px, mirror_keypoints(detected))
    return bool(mirrored < ratio * as_detected)
