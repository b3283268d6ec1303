"""Failure statistics of per-frame rows: the median, 90th percentile and share of frames over a
JPE threshold, next to the counts of failed and ``implausible`` frames.

A mean hides whether a method is a little off everywhere or right on most frames and broken on
a few; these numbers tell the two apart. Distances in mm; shares in percent.

* JPE / V2V statistics are over the frames fitted (``status == "ok"``) that have the metric.
* ``failed``: frames whose status is not ``ok`` (no body written).
* ``implausible``: frames of any status whose flags hold ``implausible`` (a body outside the
  human range, written but marked).
* ``unsupported``: frames whose flags hold ``unsupported`` (a body that floats above the scene
  or has sunk into it, written but marked).
* ``recovered``: warm-started frames whose fit went wrong and was replaced by a fresh start's
  (flag ``recovered``).
* ``mirrored``: frames fitted to their keypoints with left and right exchanged (flag
  ``keypoints_mirrored``: the fit found the detector had mirrored the person).
* ``broken``: frames over the threshold plus failed frames that have ground truth, in percent of
  the scored frames plus those failed ones, so a method cannot look better by failing a frame.
"""
from __future__ import annotations

import math

import numpy as np

FAIL_JPE_MM = 250.0
FAILURE_COLS = [("frames", "frames"), ("failed", "failed"), ("implausible", "implausible"),
                ("unsupported", "unsupported"), ("recovered", "recovered"),
                ("mirrored", "mirrored labels"),
                ("jpe", "JPE mean"), ("jpe_median", "JPE median"), ("jpe_p90", "JPE p90"),
                ("jpe_over", f"JPE > {FAIL_JPE_MM:.0f} mm (%)"), ("broken", f"> {FAIL_JPE_MM:.0f} mm or failed (%)"),
                ("v2v", "V2V mean"), ("v2v_median", "V2V median"), ("v2v_p90", "V2V p90")]


def finite(values) -> np.ndarray:
    """(K,) float64 of the values that are numbers and finite (None, '' and NaN dropped)."""
    out = []
    for x in values:
        if x is None or x == "":
            continue
        try:
            f = float(x)
        except (TypeError, ValueError):
            continue
        if math.isfinite(f):
            out.append(f)
    return np.asarray(out, dtype=np.float64)


def robust_stats(values, threshold: float = FAIL_JPE_MM) -> dict:
    """{'n', 'mean', 'median', 'p90', 'over', 'over_n'} of ``values`` (mm): 'over' = percent
    (and 'over_n' the count) of the values strictly greater than ``threshold``; NaN everywhere when there is no value. The 90th
    percentile interpolates linearly between order statistics (numpy's default)."""
    v = finite(values)
    if len(v) == 0:
        nan = float("nan")
        return {"n": 0, "mean": nan, "median": nan, "p90": nan, "over": nan, "over_n": 0}
    over_n = int(np.count_nonzero(v > threshold))
    return {"n": int(len(v)), "mean": float(v.mean()), "median": float(np.median(v)),
            "p90": float(np.percentile(v, 90.0)), "over": 100.0 * over_n / len(v), "over_n": over_n}


def has_flag(row: dict, flag: str) -> bool:
    """Whether the row's ``flags`` (';'-joined, as ``collect`` writes them, or a list) hold ``flag``."""
    flags = row.get("flags") or ""
    if isinstance(flags, str):
        flags = flags.split(";")
    return flag in flags


def failure_row(rows: list[dict], threshold: float = FAIL_JPE_MM) -> dict:
    """The failure statistics of one group of rows (see the module docstring for the keys)."""
    ok = [r for r in rows if r.get("status") == "ok"]
    failed = [r for r in rows if r.get("status") != "ok"]
    j = robust_stats([r.get("jpe") for r in ok], threshold)
    v = robust_stats([r.get("v2v") for r in ok], threshold)
    failed_gt = sum(1 for r in failed if r.get("has_gt"))
    denom = j["n"] + failed_gt
    over_n = j["over_n"]
    return {"frames": len(rows), "fitted": len(ok), "failed": len(failed),
            "implausible": sum(1 for r in rows if has_flag(r, "implausible")),
            "unsupported": sum(1 for r in rows if has_flag(r, "unsupported")),
            "recovered": sum(1 for r in rows if has_flag(r, "recovered")),
            "mirrored": sum(1 for r in rows if has_flag(r, "keypoints_mirrored")),
            "scored": j["n"], "jpe": j["mean"], "jpe_median": j["median"], "jpe_p90": j["p90"], "jpe_over": j["over"],
            "jpe_over_n": over_n, "broken": 100.0 * (over_n + failed_gt) / denom if denom else float("nan"),
            "v2v": v["mean"], "v2v_median": v["median"], "v2v_p90": v["p90"]}


def failure_summary(rows, group_keys=(), method_order=None) -> list[dict]:
    """One dict per (method, *group_keys): 'method', the group values and ``failure_row``'s keys,
    methods in ``method_order`` (then the others, sorted), groups sorted by their values."""
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["method"],) + tuple(r.get(k) for k in group_keys), []).append(r)
    order = {m: i for i, m in enumerate(method_order or [])}
    out = []
    for key in sorted(groups, key=lambda k: (order.get(k[0], len(order)), k[0]) + tuple(str(x) for x in k[1:])):
        out.append({"method": key[0], **dict(zip(group_keys, key[1:])), **failure_row(groups[key])})
    return out
