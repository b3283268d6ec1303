"""How the interface and the figure write a metric: NC and VNC as percentages, PM in
millimetres, with the direction that is better ("NC 97.1 % ↑", "PM 41 mm ↓")."""
from __future__ import annotations

import math

# key -> (label, factor from the stored value, format, unit, better direction)
FORMATS = {
    "nc": ("NC", 100.0, ".1f", " %", "↑"),      # stored as a fraction in [0, 1]
    "vnc": ("VNC", 100.0, ".1f", " %", "↑"),
    "pm": ("PM", 1.0, ".1f", " mm", "↓"),       # stored in millimetres
    "time_s": ("Time", 1.0, ".1f", " s", "↓"),
}


def value_text(key: str, value) -> str:
    """``value`` (as stored on a body) in its unit: ``97.1 %``, ``41.0 mm``; ``-`` when missing."""
    _label, factor, spec, unit, _arrow = FORMATS[key]
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "-"
    return "-" if not math.isfinite(v) else f"{v * factor:{spec}}{unit}"


def metric_text(key: str, value, arrow: bool = True) -> str:
    """``NC 97.1 % ↑``: the label, the value in its unit and (``arrow``) the better direction."""
    label, *_rest, direction = FORMATS[key]
    return f"{label} {value_text(key, value)}" + (f" {direction}" if arrow else "")
