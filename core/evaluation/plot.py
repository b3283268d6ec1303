"""A PNG of the metrics by visibility bin, one line per method (matplotlib, Agg backend)."""
from __future__ import annotations

import math
from pathlib import Path

from .tables import VIS_ORDER, methods_in

PANELS = (("jpe", "JPE (mm)", 1.0), ("v2v", "V2V (mm)", 1.0), ("nc", "NC (%)", 100.0), ("vnc", "VNC (%)", 100.0))


def plot_by_visibility(by_vis: list[dict], rows, path) -> Path:
    """Write the plot to ``path`` (PNG); ``by_vis`` = the 'by_visibility' summary."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(PANELS), figsize=(4 * len(PANELS), 3.4))
    x = list(range(len(VIS_ORDER)))
    for ax, (key, label, scale) in zip(axes, PANELS):
        for m in methods_in(rows):
            ys = []
            for b in VIS_ORDER:
                s = next((s for s in by_vis if s["method"] == m and s["visibility_bin"] == b), None)
                v = s.get(key) if s else float("nan")
                ys.append(v if v is not None else float("nan"))
            if all(isinstance(y, float) and math.isnan(y) for y in ys):
                continue
            ax.plot(x, ys, marker="o", label=m)
        ax.set_xticks(x)
        ax.set_xticklabels(VIS_ORDER)
        ax.set_xlabel("visible body (%)")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
