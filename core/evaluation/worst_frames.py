"""The worst frames of one method: a Markdown page with one PNG per frame, so a person can look
at the failures behind the means (``fz eval`` writes ``worst_frames.md`` and ``worst_frames/``).

The frames are those of the chosen method with the highest JPE (fitted frames with ground
truth), in descending order; the method's failed frames are listed after them. Each PNG is
960 px wide and has three panels, (a) and (b) in the mirrored colour-image frame that PROX's
keypoints and calibration use (pixels, the colour camera of ``core.fit.camera.Camera``):

(a) the colour image with the BODY_25 keypoints (marker size and colour = confidence; limbs
    where both ends were detected);
(b) the frame's scan (the depth points on the body mask, projected into the colour camera,
    coloured by depth in metres) with the fitted body's vertices (red) and the ground-truth
    body's outline (green) projected over it, on the dimmed colour image;
(c) the scan and both bodies seen from above in the colour-camera frame (x, depth; metres),
    which shows an error along the viewing ray that (b) cannot.

(a) and (b) show the same window: the box around the keypoints, the scan and both bodies.
A frame whose files cannot be read gets a note on the page instead of an image (or an image
with what could be read); it never stops the evaluation.
"""
from __future__ import annotations

import io
import logging
import math
import re
from pathlib import Path

import numpy as np

from ..data.keypoints import BODY25_LIMBS
from ..errors import FZError, ParameterError
from .failures import finite
from .tables import methods_in

log = logging.getLogger(__name__)

DEFAULT_COUNT = 12
FIG_WIDTH_PX = 960
_DPI = 100
_MAX_SCAN_POINTS = 20000
_IMAGE_RE = re.compile(r"^\d{2,}_.*\.png$")


def default_method(rows) -> str | None:
    """'fz-tsv' when the rows hold it (or its old name 'ours'), else the first method present."""
    present = {r["method"] for r in rows}
    for m in ("fz-tsv", "ours"):
        if m in present:
            return m
    order = methods_in(rows)
    return order[0] if order else None


def resolve_method(rows, name: str) -> str:
    """The method name as the rows spell it: ``name`` itself, its new id, or its old name."""
    from ..fit.config import ALIASES

    present = {r["method"] for r in rows}
    if name in present:
        return name
    if ALIASES.get(name) in present:
        return ALIASES[name]
    for old, new in ALIASES.items():
        if new == name and old in present:
            return old
    raise ParameterError(f"--worst-method {name!r}: no results of that method (found: {', '.join(methods_in(rows))})")


def worst_rows(rows, method: str, count: int = DEFAULT_COUNT) -> list[dict]:
    """The ``count`` fitted frames of ``method`` with the highest JPE, highest first (ties by
    recording and frame name); frames without a JPE are left out."""
    scored = [r for r in rows if r["method"] == method and r.get("status") == "ok" and len(finite([r.get("jpe")]))]
    scored.sort(key=lambda r: (-float(r["jpe"]), r["recording"], r["frame"]))
    return scored[:max(int(count), 0)]


def image_name(rank: int, row: dict) -> str:
    """``<rank>_<recording>_<frame>.png`` (rank from 1, two digits at least)."""
    return f"{rank:02d}_{row['recording']}_{row['frame']}.png"


# -- one frame -----------------------------------------------------------------------------------
def _frame_inputs(dataset, rec: str, frame: str) -> tuple[dict, list[str]]:
    """{'color', 'keypoints', 'scan_cam', 'camera'} of a frame (None where not readable) and the
    notes on what could not be read."""
    from ..data import read_openpose_json
    from ..fit.camera import Camera

    notes: list[str] = []
    out: dict = {"color": None, "keypoints": None, "scan_cam": None, "camera": None}
    try:
        cam2world = dataset.cam2world(dataset.scene_name(rec))
    except FZError as e:
        notes.append(f"no camera ({e})")
        return out, notes
    try:
        out["camera"] = Camera.from_calibration(dataset.calibration(), cam2world)
    except FZError as e:
        notes.append(f"no calibration, PROX's default colour intrinsics used ({e})")
        out["camera"] = Camera.prox_default(cam2world)
    fr = None
    for with_color in (True, False):
        try:
            fr = dataset.load_frame(rec, frame, with_color=with_color)
            break
        except FZError as e:
            notes.append(f"{'colour ' if with_color else ''}frame not loaded ({e})")
    if fr is not None:
        out["color"], out["keypoints"], out["scan_cam"] = fr.color, fr.keypoints, fr.scan_cam
        return out, notes
    try:
        out["keypoints"] = read_openpose_json(dataset.keypoints_path(rec, frame))["pose"]
    except FZError as e:
        notes.append(f"no keypoints ({e})")
    return out, notes


def _projected(camera, points_world=None, points_cam=None) -> tuple[np.ndarray, np.ndarray]:
    """((K, 2) pixels, (K,) depth m) of the points in front of the camera (z > 5 cm)."""
    pc = camera.to_cam_np(points_world) if points_cam is None else np.asarray(points_cam, np.float64).reshape(-1, 3)
    uv, z = camera.project_cam_np(pc)
    keep = z > 0.05
    return uv[keep], z[keep]


def _silhouette(uv: np.ndarray, faces: np.ndarray, box, max_side: int = 900) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """((h, w) float32 0/1 mask of the projected triangles inside ``box``, (w,) u and (h,) v of its
    pixel centres in image pixels), drawn at most ``max_side`` pixels on the longer side."""
    import cv2

    u0, u1, v0, v1 = box
    scale = max_side / max(u1 - u0, v1 - v0)
    w, h = max(int(round((u1 - u0) * scale)), 1), max(int(round((v1 - v0) * scale)), 1)
    mask = np.zeros((h, w), np.uint8)
    px = np.round((uv - [u0, v0]) * scale * 16).astype(np.int64)  # 4 fractional bits for cv2
    tris = px[faces].astype(np.int32)
    # keep triangles with every corner within a generous window (cv2 coordinates must stay small)
    ok = np.all(np.abs(tris) < 2 ** 26, axis=(1, 2))
    for tri in tris[ok]:  # one by one: cv2.fillPoly fills overlapping polygons even-odd
        cv2.fillConvexPoly(mask, tri, (1,), lineType=cv2.LINE_8, shift=4)
    return mask.astype(np.float32), u0 + (np.arange(w) + 0.5) / scale, v0 + (np.arange(h) + 0.5) / scale


def _draw_body(ax, uv, faces, box, color: str, label: str, fill: bool):
    """A body projected: its silhouette's outline when the faces are known, and (``fill``, or
    without faces) its vertices as dots over a light fill of the silhouette. Returns a legend
    handle."""
    from matplotlib.lines import Line2D

    outlined = False
    if faces is not None and len(faces):
        mask, us, vs = _silhouette(uv, faces, box)
        if mask.any():
            if fill:
                rgba = np.zeros(mask.shape + (4,), np.float32)
                rgba[..., :3] = matplotlib_color(color)
                rgba[..., 3] = 0.2 * mask
                ax.imshow(rgba, extent=(us[0], us[-1], vs[-1], vs[0]), interpolation="nearest", zorder=3)
            ax.contour(us, vs, mask, levels=[0.5], colors=[color], linewidths=1.2, zorder=5)
            outlined = True
    if fill or not outlined:
        ax.scatter(uv[:, 0], uv[:, 1], s=0.8, c=color, alpha=0.6, linewidths=0, zorder=4)
    return Line2D([], [], color=color, lw=1.5, label=label)


def matplotlib_color(name: str) -> tuple[float, float, float]:
    from matplotlib.colors import to_rgb

    return to_rgb(name)


def _projected_mesh(camera, vertices_world, faces) -> tuple[np.ndarray, np.ndarray | None]:
    """((V', 2) pixels of the vertices in front of the camera, the faces among those vertices or
    None when ``faces`` is None)."""
    pc = camera.to_cam_np(vertices_world)
    uv, z = camera.project_cam_np(pc)
    keep = z > 0.05
    if faces is None:
        return uv[keep], None
    faces = np.asarray(faces, np.int64)
    remap = np.cumsum(keep) - 1
    return uv[keep], remap[faces[keep[faces].all(1)]]


def _crop(color: np.ndarray, box, max_side: int = 900):
    """(the part of the (H, W, 3) image inside ``box``, subsampled to at most ``max_side`` pixels
    on the longer side, its imshow extent in image pixels), or None when the box misses the image."""
    H, W = color.shape[:2]
    c0, c1 = max(int(math.floor(box[0])), 0), min(int(math.ceil(box[1])), W)
    r0, r1 = max(int(math.floor(box[2])), 0), min(int(math.ceil(box[3])), H)
    if c1 <= c0 or r1 <= r0:
        return None
    step = max(1, math.ceil(max(c1 - c0, r1 - r0) / max_side))
    part = color[r0:r1:step, c0:c1:step]
    return part, (c0 - 0.5, c0 + part.shape[1] * step - 0.5, r0 + part.shape[0] * step - 0.5, r0 - 0.5)


def _view_box(point_sets, width: int, height: int) -> tuple[float, float, float, float]:
    """(u0, u1, v0, v1): the box around all 2D points with a 10 % margin, kept within one image
    size of the image on every side; the whole image when there is no point."""
    pts = [p for p in point_sets if p is not None and len(p)]
    if not pts:
        return 0.0, float(width), 0.0, float(height)
    allp = np.concatenate(pts, 0)
    lo = np.clip(allp.min(0), [-width, -height], [2 * width, 2 * height])
    hi = np.clip(allp.max(0), lo + 50.0, [2 * width, 2 * height])
    hi = np.maximum(hi, lo + 50.0)
    size = hi - lo
    lo, hi = lo - 0.1 * size, hi + 0.1 * size
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def _title(rank: int, row: dict, method: str) -> str:
    def mm(key):
        v = finite([row.get(key)])
        return f"{v[0]:.0f} mm" if len(v) else "-"

    vr = finite([row.get("visible_ratio")])
    parts = [f"JPE {mm('jpe')}", f"V2V {mm('v2v')}", f"PM {mm('pm')}"]
    if len(vr):
        parts.append(f"visible {100 * vr[0]:.0f} %")
    flags = row.get("flags") or "none"
    return (f"#{rank}  {row['recording']} / {row['frame']}\n{method}: " + ", ".join(parts)
            + f"; flags: {flags.replace(';', ', ')}")


def render_frame(dataset, row: dict, results_root, rank: int = 1, method: str | None = None) -> tuple[bytes, list[str]]:
    """(PNG bytes, notes) of one frame of a row from ``collect`` (see the module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..data import read_fit_mesh

    rec, frame = row["recording"], row["frame"]
    inputs, notes = _frame_inputs(dataset, rec, frame)
    camera = inputs["camera"]
    if camera is None:
        raise FZError(f"{rec}/{frame}: cannot project without a camera: " + "; ".join(notes))
    W, H = camera.width, camera.height
    fit_uv = gt_uv = scan_uv = scan_z = fit_faces = gt_faces = None
    mesh = Path(results_root) / row.get("method_dir", row["method"]) / rec / "meshes" / frame / "000.ply"
    top: dict = {}  # camera-frame points for the view from above
    try:
        fit_v, fit_faces = read_fit_mesh(mesh)
        fit_uv, fit_faces = _projected_mesh(camera, fit_v, fit_faces)
        top["fit"] = camera.to_cam_np(fit_v)
    except FZError as e:
        notes.append(f"no fitted mesh ({e})")
    try:
        gt = dataset.ground_truth(rec, frame)
    except FZError as e:
        gt = None
        notes.append(str(e))
    if gt is not None and "vertices_world" in gt:
        gt_v = np.asarray(gt["vertices_world"], np.float64).reshape(-1, 3)
        same_topology = fit_faces is not None and fit_uv is not None and len(gt_v) == len(fit_v)
        gt_uv, gt_faces = _projected_mesh(camera, gt_v, fit_faces if same_topology else None)
        top["gt"] = camera.to_cam_np(gt_v)
    if inputs["scan_cam"] is not None and len(inputs["scan_cam"]):
        step = max(1, math.ceil(len(inputs["scan_cam"]) / _MAX_SCAN_POINTS))
        scan_uv, scan_z = _projected(camera, points_cam=inputs["scan_cam"][::step])
        top["scan"] = np.asarray(inputs["scan_cam"][::step], np.float64)
    kp = inputs["keypoints"] if inputs["keypoints"] is not None else np.zeros((0, 3), np.float32)
    kp_ok = kp[:, 2] > 0
    box = _view_box([fit_uv, gt_uv, scan_uv, kp[kp_ok, :2]], W, H)

    bw, bh = box[1] - box[0], box[3] - box[2]
    panel_w = FIG_WIDTH_PX / _DPI / 2.9
    fig_h = float(np.clip(0.8 * panel_w * bh / bw, 2.4, 6.0)) + 0.6
    fig, axes = plt.subplots(1, 3, figsize=(FIG_WIDTH_PX / _DPI, fig_h), dpi=_DPI, width_ratios=(1.0, 1.0, 0.9))
    try:
        _draw_panels(fig, axes, inputs, box, kp, kp_ok, scan_uv, scan_z, (gt_uv, gt_faces), (fit_uv, fit_faces), notes)
        _draw_top_view(axes[2], top)
        fig.suptitle(_title(rank, row, method or row["method"]), fontsize=8)
        fig.tight_layout()
        fig.canvas.draw()
        rgba = np.asarray(fig.canvas.buffer_rgba())  # type: ignore[attr-defined]  # the Agg canvas has it
    finally:
        plt.close(fig)
    return _small_png(rgba), notes


def _draw_panels(fig, axes, inputs, box, kp, kp_ok, scan_uv, scan_z, gt, fit, notes) -> None:
    """Panels (a) and (b) of ``render_frame`` (``gt``, ``fit``: (pixels, faces or None))."""
    gt_uv, gt_faces = gt
    fit_uv, fit_faces = fit
    crop = _crop(inputs["color"], box) if inputs["color"] is not None else None
    if crop is not None:
        axes[0].imshow(crop[0], extent=crop[1], interpolation="bilinear")
        axes[1].imshow(crop[0].mean(-1), extent=crop[1], cmap="gray", vmin=0, vmax=255, alpha=0.3,
                       interpolation="bilinear")
    if kp_ok.any():
        for a, b in BODY25_LIMBS:
            if kp_ok[a] and kp_ok[b]:
                axes[0].plot(kp[[a, b], 0], kp[[a, b], 1], color="white", lw=1.0, alpha=0.7)
        sc = axes[0].scatter(kp[kp_ok, 0], kp[kp_ok, 1], s=6 + 40 * kp[kp_ok, 2], c=kp[kp_ok, 2], cmap="plasma",
                             vmin=0.0, vmax=1.0, edgecolors="black", linewidths=0.4, zorder=3)
        fig.colorbar(sc, ax=axes[0], fraction=0.046, pad=0.01).set_label("keypoint confidence", fontsize=7)
    else:
        notes.append("no keypoints detected")
    axes[0].set_title("(a) colour + 2D keypoints", fontsize=8)
    if scan_uv is not None and len(scan_uv):
        sc = axes[1].scatter(scan_uv[:, 0], scan_uv[:, 1], s=2.0, c=scan_z, cmap="cividis", linewidths=0, zorder=2)
        fig.colorbar(sc, ax=axes[1], fraction=0.046, pad=0.01).set_label("scan depth (m)", fontsize=7)
    handles = []
    if gt_uv is not None and len(gt_uv):
        handles.append(_draw_body(axes[1], gt_uv, gt_faces, box, "lime", "ground truth", fill=False))
    if fit_uv is not None and len(fit_uv):
        handles.append(_draw_body(axes[1], fit_uv, fit_faces, box, "red", "fitted body", fill=True))
    if handles:
        axes[1].legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.7)
    axes[1].set_title("(b) scan by depth, bodies projected", fontsize=8)
    for ax in axes[:2]:
        ax.set_xlim(box[0], box[1])
        ax.set_ylim(box[3], box[2])
        ax.set_aspect("equal")
        ax.set_facecolor("#202020")
        ax.tick_params(labelsize=6)


def _draw_top_view(ax, top: dict) -> None:
    """Panel (c): the scan and both bodies seen from above in the colour-camera frame (x right,
    depth up), so an error along the viewing ray, which (b) cannot show, is seen at once."""
    style = {"scan": ("#7090c0", 1.5, "scan"), "gt": ("lime", 0.8, "ground truth"), "fit": ("red", 0.8, "fitted body")}
    pts = []
    for key in ("scan", "gt", "fit"):
        p = top.get(key)
        if p is None or not len(p):
            continue
        p = p[:: max(1, math.ceil(len(p) / 6000))]
        color, size, label = style[key]
        ax.scatter(p[:, 0], p[:, 2], s=size, c=color, alpha=0.6, linewidths=0, label=label)
        pts.append(p)
    ax.set_title("(c) from above (camera frame)", fontsize=8)
    ax.set_xlabel("x (m)", fontsize=7)
    ax.set_ylabel("depth (m)", fontsize=7)
    ax.tick_params(labelsize=6)
    ax.set_facecolor("#202020")
    if pts:
        allp = np.concatenate(pts, 0)
        lo, hi = allp[:, [0, 2]].min(0), allp[:, [0, 2]].max(0)
        mid, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2 * 1.1, 0.3)
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_aspect("equal")
        ax.grid(alpha=0.2)


def _small_png(rgba: np.ndarray) -> bytes:
    """(H, W, 4) uint8 pixels as a PNG with a 256-colour palette (about a fifth of the size of a
    true-colour one); the octree palette keeps the colour bars' gradients, median cut does not."""
    from PIL import Image

    out = io.BytesIO()
    im = Image.fromarray(np.ascontiguousarray(rgba[..., :3]), "RGB")
    im.quantize(256, method=Image.Quantize.FASTOCTREE).save(out, format="PNG", optimize=True)
    return out.getvalue()


# -- the page ------------------------------------------------------------------------------------
def _fmt(x, scale=1.0, digits=1) -> str:
    v = finite([x])
    return f"{v[0] * scale:.{digits}f}" if len(v) else "-"


def write_worst_frames(dataset, rows, results_root, out_dir, method: str | None = None,
                       count: int = DEFAULT_COUNT) -> Path:
    """Write ``out_dir/worst_frames.md`` and ``out_dir/worst_frames/<rank>_<rec>_<frame>.png``
    for the ``count`` frames of ``method`` (default ``default_method``) with the highest JPE.
    Images of an earlier run that are not part of this one are removed. Returns the page's path."""
    from ..data.atomic import atomic_write_bytes, atomic_write_text

    out_dir = Path(out_dir)
    method = resolve_method(rows, method) if method else default_method(rows)
    img_dir = out_dir / "worst_frames"
    worst = worst_rows(rows, method, count) if method else []
    mine = [r for r in rows if r["method"] == method]
    failed = [r for r in mine if r.get("status") != "ok"]
    scored = len(worst_rows(rows, method, len(mine))) if method else 0
    lines = [f"# Worst frames: {method or '-'}", "",
             f"The {len(worst)} frame(s) of `{method}` with the highest JPE, highest first, of {scored} scored "
             f"frame(s); {len(failed)} failed frame(s) are listed at the end. Each image: (a) the colour image with the "
             "2D keypoints (marker size and colour = confidence); (b) the frame's scan (depth points on the body mask, "
             "coloured by depth) with the fitted body (red) and the ground-truth body (green) projected into the "
             "colour camera; (c) the scan and both bodies seen from above (camera frame), where an error in depth "
             "shows. Distances in mm.", ""]
    if worst:
        lines += ["| rank | recording | frame | JPE | V2V | PM | scene type | visible (%) | flags |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for i, r in enumerate(worst, 1):
            lines.append(f"| {i} | {r['recording']} | {r['frame']} | {_fmt(r.get('jpe'))} | {_fmt(r.get('v2v'))} | "
                         f"{_fmt(r.get('pm'))} | {r.get('scene_type') or '-'} | {_fmt(r.get('visible_ratio'), 100, 0)} | "
                         f"{(r.get('flags') or '').replace(';', ', ') or '-'} |")
        lines.append("")
    else:
        lines += ["No frame of this method has a JPE (no ground truth, or none fitted).", ""]
    written = set()
    for i, r in enumerate(worst, 1):
        name = image_name(i, r)
        lines.append(f"## {i}. {r['recording']} / {r['frame']}: JPE {_fmt(r.get('jpe'))} mm\n")
        try:
            png, notes = render_frame(dataset, r, results_root, rank=i, method=method)
        except (FZError, OSError, ValueError) as e:
            log.warning("worst frames: %s/%s: no image (%s)", r["recording"], r["frame"], e)
            lines.append(f"No image: {e}\n")
            continue
        atomic_write_bytes(img_dir / name, png)
        written.add(name)
        lines.append(f"![{r['recording']} {r['frame']}](worst_frames/{name})\n")
        if notes:
            lines.append("Not shown: " + "; ".join(notes) + "\n")
    if failed:
        lines += ["## Failed frames", "", "| recording | frame | status | flags |", "|---|---|---|---|"]
        lines += [f"| {r['recording']} | {r['frame']} | {r.get('status')} | {(r.get('flags') or '').replace(';', ', ') or '-'} |"
                  for r in sorted(failed, key=lambda r: (r["recording"], r["frame"]))]
        lines.append("")
    if img_dir.is_dir():
        for p in img_dir.iterdir():
            if p.is_file() and _IMAGE_RE.match(p.name) and p.name not in written:
                p.unlink()
    page = out_dir / "worst_frames.md"
    atomic_write_text(page, "\n".join(lines))
    return page
