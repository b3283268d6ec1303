"""Per-frame metric rows of every method folder under a results root.

A results root holds one sub-folder per method, each the ``--out`` of ``fz fit`` (with its
``run.json`` and ``<rec>/{results,meshes,metrics}``). For every frame's metrics JSON one row is
made: method, recording, frame, status, flags, time, has_gt; against ground truth (when
``ProxDataset.ground_truth`` returns one) jpe, v2v, pa_jpe, pa_v2v in mm (BODY_25 keypoints:
gt ``body25_world`` vs the fit's ``body25_world``; vertices: gt ``vertices_world`` vs the mesh,
same topology); from the fit (computed with the scene SDF and the full scan) pm (mm), pm_sq
(1e-3 m^2, the reference's figure), nc and vnc (0..1); scene_type and visible_ratio from the
ground truth or ``manifest.csv``.
"""
from __future__ import annotations

import csv
import json
import logging
from pathlib import Path

import numpy as np

from ..metrics import jpe, pa_jpe, pa_v2v, v2v

log = logging.getLogger(__name__)

VIS_BINS = ((0.0, 0.25, "0-25"), (0.25, 0.5, "25-50"), (0.5, 0.75, "50-75"), (0.75, 1.0001, "75-100"))


def visibility_bin(ratio) -> str | None:
    """'0-25' | '25-50' | '50-75' | '75-100' (percent of the body visible), None when unknown."""
    if ratio is None or not np.isfinite(ratio):
        return None
    for lo, hi, name in VIS_BINS:
        if lo <= ratio < hi:
            return name
    return VIS_BINS[-1][2]


def read_manifest(data_root) -> dict:
    """``manifest.csv`` (recording, frame, scene_type, visible_ratio) -> {(rec, frame): row}."""
    path = Path(data_root) / "manifest.csv"
    if not path.is_file():
        return {}
    out = {}
    with open(path, newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            out[(row.get("recording"), row.get("frame"))] = row
    return out


def method_dirs(results_root) -> list[Path]:
    """Sub-folders of ``results_root`` that hold ``fz fit`` results (a run.json or metrics/)."""
    root = Path(results_root)
    return sorted(p for p in root.iterdir() if p.is_dir() and ((p / "run.json").is_file() or any(p.glob("*/metrics"))))


def _scalar(x):
    a = np.asarray(x)
    return a.item() if a.size == 1 else a


def collect(dataset, results_root, progress: bool = False) -> list[dict]:
    """One dict per (method, recording, frame) found; see the module docstring for the keys."""
    from ..data import read_fit_mesh
    from ..errors import FZError

    manifest = read_manifest(dataset.root)
    rows = []
    dirs = method_dirs(results_root)
    files = [(d, m) for d in dirs for m in sorted(d.glob("*/metrics/*.json"))]
    it = files
    if progress:
        try:
            from tqdm import tqdm

            it = tqdm(files, desc="fz eval", unit="frame")
        except ImportError:  # pragma: no cover
            pass
    gt_cache: dict = {}
    for mdir, mfile in it:
        rec, frame = mfile.parent.parent.name, mfile.stem
        try:
            rec_json = json.loads(mfile.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            log.warning("%s: unreadable metrics (%s)", mfile, e)
            continue
        row = {"method": rec_json.get("method") or mdir.name, "method_dir": mdir.name, "recording": rec,
               "frame": frame, "status": rec_json.get("status", "ok"), "flags": ";".join(rec_json.get("flags", []))}
        fit_m = rec_json.get("metrics") or {}
        for k in ("pm", "pm_sq", "nc", "vnc"):
            row[k] = fit_m.get(k)
        tim = rec_json.get("timings") or {}
        row["time_s"] = tim.get("total")
        row["warm_started"] = bool(rec_json.get("warm_started", False))
        key = (rec, frame)
        if key not in gt_cache:
            try:
                gt_cache[key] = dataset.ground_truth(rec, frame)
            except FZError as e:
                log.warning("%s", e)
                gt_cache[key] = None
        gt = gt_cache[key]
        row["has_gt"] = gt is not None
        man = manifest.get(key, {})
        row["scene_type"] = str(_scalar(gt["scene_type"])) if gt is not None and "scene_type" in gt else man.get("scene_type")
        vr = _scalar(gt["visible_ratio"]) if gt is not None and "visible_ratio" in gt else man.get("visible_ratio")
        row["visible_ratio"] = float(vr) if vr not in (None, "") else None
        row["visibility_bin"] = visibility_bin(row["visible_ratio"])
        if row["status"] == "ok" and gt is not None:
            mesh = mdir / rec / "meshes" / frame / "000.ply"
            try:
                verts, _ = read_fit_mesh(mesh)
            except FZError as e:
                log.warning("%s", e)
                verts = None
            if verts is not None and "vertices_world" in gt and verts.shape == np.asarray(gt["vertices_world"]).shape:
                row["v2v"] = v2v(verts, gt["vertices_world"])
                row["pa_v2v"] = pa_v2v(verts, gt["vertices_world"])
            elif verts is not None and "vertices_world" in gt:
                log.warning("%s: %d vertices, ground truth has %d (another topology): no V2V", mesh, len(verts),
                            len(gt["vertices_world"]))
            b25 = rec_json.get("body25_world")
            if b25 is not None and "body25_world" in gt:
                row["jpe"] = jpe(np.asarray(b25), gt["body25_world"])
                row["pa_jpe"] = pa_jpe(np.asarray(b25), gt["body25_world"])
        rows.append(row)
    return rows
