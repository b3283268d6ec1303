"""Anatomical joint limits for the analytic pose prior (no licensed data needed).

Limits are boxes on the axis-angle components of each joint's rotation, in the canonical
frame's axes at rest (x = body left, y = up, z = forward), radians. They are written for the
left side; the right side mirrors them (x kept, y and z negated and swapped).

Checked directions (tests/test_body_models.py verifies them on the models):
* knee: +x flexes (the foot goes backward); hip: -x flexes (the leg goes forward, sitting);
* hip: +z abducts the left leg (it moves to the body's left);
* elbow (arms hanging down and out): flexion brings the hand forward; for the left arm the
  rotation vector points to -x and -y, for the right arm to -x and +y.
"""
from __future__ import annotations

import math

import torch

D = math.pi / 180.0

# name -> ((x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi)) in degrees, left side / centre.
_LEFT_LIMITS_DEG = {
    "hip": ((-135, 40), (-50, 50), (-35, 75)),
    "knee": ((-5, 150), (-20, 20), (-15, 15)),
    "ankle": ((-45, 40), (-25, 25), (-30, 30)),
    "collar": ((-20, 20), (-25, 25), (-20, 25)),
    "shoulder": ((-110, 110), (-100, 100), (-100, 100)),
    "elbow": ((-140, 20), (-140, 20), (-40, 40)),
    "wrist": ((-70, 70), (-40, 40), (-70, 70)),
    # centre joints (no mirror)
    "spine": ((-25, 35), (-20, 20), (-20, 20)),
    "neck": ((-30, 40), (-40, 40), (-25, 25)),
    "head": ((-30, 40), (-40, 40), (-25, 25)),
}


def _kind(name: str) -> tuple[str, str]:
    side = "left" if name.startswith("left_") else "right" if name.startswith("right_") else "centre"
    base = name.split("_", 1)[1] if side != "centre" else name
    base = base.rstrip("0123456789")
    return side, base


def limits_for(joint_names: list[str]) -> torch.Tensor:
    """(J, 3, 2) float32 radians: [lower, upper] per axis for each named joint."""
    out = torch.empty(len(joint_names), 3, 2)
    for j, name in enumerate(joint_names):
        side, base = _kind(name)
        lim = _LEFT_LIMITS_DEG.get(base, ((-180, 180),) * 3)
        (xl, xh), (yl, yh), (zl, zh) = lim
        if side == "right":
            yl, yh = -yh, -yl
            zl, zh = -zh, -zl
        out[j] = torch.tensor([[xl, xh], [yl, yh], [zl, zh]]) * D
    return out


def bend_joints_for(joint_names: list[str]) -> dict[str, tuple[int, int, float]]:
    """Elbows and knees: name -> (joint index, axis, sign); ``sign * theta[axis] > 0`` is the
    impossible (hyper-extension) direction, penalised by the bending prior exp(sign*theta)^2."""
    table = {
        "left_knee": (0, -1.0),
        "right_knee": (0, -1.0),
        "left_elbow": (1, 1.0),
        "right_elbow": (1, -1.0),
    }
    return {n: (joint_names.index(n), ax, s) for n, (ax, s) in table.items() if n in joint_names}
