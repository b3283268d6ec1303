"""Aggregate per-frame rows into the paper's tables (Markdown and CSV).

Means are over successfully fitted frames (``status == "ok"``) that have the metric; NC and VNC
are reported in percent, distances in mm, PM also as the reference's squared figure (1e-3 m^2).
"""
from __future__ import annotations

import csv
import io
import math

import numpy as np

from ..fit.config import ALIASES, METHODS
from .failures import FAILURE_COLS, failure_summary

# Results written before the method had its descriptive id still carry the old names.
METHOD_ORDER = (*METHODS, "fz-tsv-before", *ALIASES, "ours-before")
ABLATIONS = tuple(m for m in METHOD_ORDER if m.startswith(("fz-tsv", "ours")))
METRIC_COLS = [("jpe", "JPE (mm)", 1.0), ("v2v", "V2V (mm)", 1.0), ("pa_jpe", "p.JPE (mm)", 1.0),
               ("pa_v2v", "p.V2V (mm)", 1.0), ("pm", "PM (mm)", 1.0), ("pm_sq", "PM (1e-3 m^2)", 1.0),
               ("nc", "NC (%)", 100.0), ("vnc", "VNC (%)", 100.0)]
VIS_ORDER = ("0-25", "25-50", "50-75", "75-100")


def _mean(values) -> float:
    v = [float(x) for x in values if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return float(np.mean(v)) if v else float("nan")


def methods_in(rows) -> list[str]:
    present = {r["method"] for r in rows}
    return [m for m in METHOD_ORDER if m in present] + sorted(present - set(METHOD_ORDER))


def summarise(rows, group_keys=()) -> list[dict]:
    """One dict per (method, *group_keys) with n, failed, the metric means and the mean time."""
    groups: dict = {}
    for r in rows:
        key = (r["method"],) + tuple(r.get(k) for k in group_keys)
        groups.setdefault(key, []).append(r)
    order = {m: i for i, m in enumerate(methods_in(rows))}
    out = []
    for key in sorted(groups, key=lambda k: (order.get(k[0], 99),) + tuple(str(x) for x in k[1:])):
        g = groups[key]
        ok = [r for r in g if r.get("status") == "ok"]
        s = {"method": key[0], **{k: v for k, v in zip(group_keys, key[1:])}, "n": len(ok), "failed": len(g) - len(ok)}
        for col, _, scale in METRIC_COLS:
            s[col] = _mean([r.get(col) for r in ok]) * scale
        s["time_s"] = _mean([r.get("time_s") for r in ok])
        s["time_cold_s"] = _mean([r.get("time_s") for r in ok if not r.get("warm_started")])
        s["time_warm_s"] = _mean([r.get("time_s") for r in ok if r.get("warm_started")])
        out.append(s)
    return out


def _fmt(x) -> str:
    if isinstance(x, float):
        return "-" if math.isnan(x) else f"{x:.2f}"
    return "-" if x is None else str(x)


def markdown(summary: list[dict], columns: list[tuple[str, str]]) -> str:
    """A Markdown table of ``summary`` rows, ``columns`` = [(key, header)]."""
    lines = ["| " + " | ".join(h for _, h in columns) + " |", "|" + "---|" * len(columns)]
    for s in summary:
        lines.append("| " + " | ".join(_fmt(s.get(k)) for k, _ in columns) + " |")
    return "\n".join(lines)


def to_csv(summary: list[dict], columns: list[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for s in summary:
        w.writerow({k: ("" if isinstance(s.get(k), float) and math.isnan(s[k]) else s.get(k)) for k in columns})
    return buf.getvalue()


def metric_columns(prefix=()) -> list[tuple[str, str]]:
    return list(prefix) + [("n", "frames"), ("failed", "failed")] + [(k, h) for k, h, _ in METRIC_COLS]


def build_tables(rows) -> dict:
    """{name: (markdown, csv, summary)} for 'overall', 'by_scene_type', 'by_visibility', 'ablations',
    'timing', and the failure statistics 'failures', 'failures_by_scene_type',
    'failures_by_visibility' (median, p90, share over 250 mm; see ``failures``)."""
    tables = {}
    overall = summarise(rows)
    cols = metric_columns([("method", "method")])
    tables["overall"] = (markdown(overall, cols), to_csv(overall, [k for k, _ in cols]), overall)
    by_type = summarise([r for r in rows if r.get("scene_type")], ("scene_type",))
    cols = metric_columns([("method", "method"), ("scene_type", "scene type")])
    tables["by_scene_type"] = (markdown(by_type, cols), to_csv(by_type, [k for k, _ in cols]), by_type)
    by_vis = summarise([r for r in rows if r.get("visibility_bin")], ("visibility_bin",))
    by_vis.sort(key=lambda s: (methods_in(rows).index(s["method"]), VIS_ORDER.index(s["visibility_bin"])
                               if s["visibility_bin"] in VIS_ORDER else 9))
    cols = metric_columns([("method", "method"), ("visibility_bin", "visible (%)")])
    tables["by_visibility"] = (markdown(by_vis, cols), to_csv(by_vis, [k for k, _ in cols]), by_vis)
    abl = [s for s in overall if s["method"] in ABLATIONS]
    cols = metric_columns([("method", "method")])
    tables["ablations"] = (markdown(abl, cols), to_csv(abl, [k for k, _ in cols]), abl)
    tcols = [("method", "method"), ("n", "frames"), ("time_s", "s / frame"), ("time_cold_s", "s / frame (cold)"),
             ("time_warm_s", "s / frame (warm start)")]
    tables["timing"] = (markdown(overall, tcols), to_csv(overall, [k for k, _ in tcols]), overall)
    tables.update(failure_tables(rows))
    return tables


def failure_tables(rows) -> dict:
    """{'failures', 'failures_by_scene_type', 'failures_by_visibility'}: (markdown, csv, summary)."""
    order = methods_in(rows)
    out = {}
    for name, key, header in (("failures", None, None), ("failures_by_scene_type", "scene_type", "scene type"),
                              ("failures_by_visibility", "visibility_bin", "visible (%)")):
        sub = [r for r in rows if key is None or r.get(key)]
        summary = failure_summary(sub, (key,) if key else (), order)
        if key == "visibility_bin":
            summary.sort(key=lambda s: (order.index(s["method"]), VIS_ORDER.index(s[key]) if s[key] in VIS_ORDER else 9))
        cols: list[tuple[str, str]] = [("method", "method")] + ([(key, str(header))] if key else []) + FAILURE_COLS
        csv_cols = [k for k, _ in cols] + ["fitted", "scored", "jpe_over_n"]
        out[name] = (markdown(summary, cols), to_csv(summary, csv_cols), summary)
    return out


def per_frame_csv(rows) -> str:
    cols = ["method", "recording", "frame", "status", "flags", "scene_type", "visible_ratio", "visibility_bin",
            "jpe", "v2v", "pa_jpe", "pa_v2v", "pm", "pm_sq", "nc", "vnc", "time_s", "warm_started"]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k) for k in cols})
    return buf.getvalue()
