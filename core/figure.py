"""Figure composition, Blender-free: tiling rendered cells into one labelled PNG grid.

Used by the Blender extension's ``fz.render_figure`` (which renders the cells with Cycles) and
usable on its own. Images are numpy arrays, ``(H, W, 3)`` or ``(H, W, 4)``, uint8 (0..255) or
float (0..1), rows from the top (image convention, not Blender's bottom-up pixel buffers).

Also the pose of the figure's side-view camera: ``side_view_cam2world`` (world frame, OpenCV
camera axes, like ``cam2world``).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import ParameterError

BACKGROUND = (255, 255, 255)
LABEL_COLOR = (20, 20, 20)


def to_uint8_rgb(image, background=BACKGROUND) -> np.ndarray:
    """``image`` (H, W[, 3|4]) uint8 or float in [0, 1] -> (H, W, 3) uint8; an alpha channel is
    composited over ``background``."""
    a = np.asarray(image)
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ParameterError(f"image must be (H, W), (H, W, 3) or (H, W, 4), got {a.shape}")
    f: np.ndarray = a.astype(np.float64) / 255.0 if a.dtype == np.uint8 else np.clip(a.astype(np.float64), 0.0, 1.0)
    if f.shape[2] == 4:
        bg = np.asarray(background, np.float64)[:3] / 255.0
        f = f[:, :, :3] * f[:, :, 3:] + bg * (1.0 - f[:, :, 3:])
    return np.clip(np.round(f * 255.0), 0, 255).astype(np.uint8)


def alpha_over(base, overlay, opacity: float = 1.0) -> np.ndarray:
    """``overlay`` (H, W, 4) composited over ``base`` (H, W, 3): (H, W, 3) uint8. Both uint8
    or float in [0, 1], same size. ``opacity`` scales the overlay's alpha."""
    b = to_uint8_rgb(base).astype(np.float64) / 255.0
    o = np.asarray(overlay)
    o = o.astype(np.float64) / 255.0 if o.dtype == np.uint8 else np.clip(o.astype(np.float64), 0.0, 1.0)
    if o.ndim != 3 or o.shape[2] != 4:
        raise ParameterError(f"overlay must be (H, W, 4), got {o.shape}")
    if o.shape[:2] != b.shape[:2]:
        raise ParameterError(f"overlay is {o.shape[1]}x{o.shape[0]}, base is {b.shape[1]}x{b.shape[0]}")
    alpha = o[:, :, 3:] * float(opacity)
    out = o[:, :, :3] * alpha + b * (1.0 - alpha)
    return np.clip(np.round(out * 255.0), 0, 255).astype(np.uint8)


def resize(image, width: int, height: int) -> np.ndarray:
    """(H, W, 3) uint8 resized to ``width`` x ``height`` (area filter when shrinking)."""
    from PIL import Image

    img = Image.fromarray(to_uint8_rgb(image))
    return np.asarray(img.resize((int(width), int(height)), Image.Resampling.BOX if img.width > width else Image.Resampling.BILINEAR))


def text_cell(lines, width: int, height: int, background=BACKGROUND, color=LABEL_COLOR) -> np.ndarray:
    """A (height, width, 3) uint8 cell with ``lines`` of text, top-left aligned."""
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (int(width), int(height)), tuple(background))
    draw = ImageDraw.Draw(img)
    font = _font(max(10, int(height) // 14))
    y = 6
    for line in lines:
        draw.text((8, y), str(line), fill=tuple(color), font=font)
        y += _line_height(font) + 3
    return np.asarray(img)


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: no size argument
        return ImageFont.load_default()


def _line_height(font) -> int:
    box = font.getbbox("Ag")
    return int(box[3] - box[1]) + 2


def compose_grid(cells, col_labels=None, row_labels=None, gap: int = 4, background=BACKGROUND,
                 label_size: int = 14, return_boxes: bool = False):
    """Tile ``cells`` (a list of rows, each a list of images or None for an empty cell) into one
    (H, W, 3) uint8 image. Every row takes the height of its tallest cell, every column the
    width of its widest; cells are centred. ``col_labels`` (one per column) go above the grid,
    ``row_labels`` (one per row) to its left. With ``return_boxes``: (image, boxes), boxes[r][c]
    the (x0, y0, x1, y1) pixel box of each cell (None for an empty one)."""
    from PIL import Image, ImageDraw

    rows = [list(r) for r in cells]
    if not rows or not any(c is not None for r in rows for c in r):
        raise ParameterError("compose_grid: no cells")
    ncols = max(len(r) for r in rows)
    rows = [r + [None] * (ncols - len(r)) for r in rows]
    imgs = [[None if c is None else to_uint8_rgb(c, background) for c in r] for r in rows]
    col_w = [max((c.shape[1] for c in col if c is not None), default=0) for col in zip(*imgs)]
    row_h = [max((c.shape[0] for c in r if c is not None), default=0) for r in imgs]
    font = _font(label_size)
    lh = _line_height(font)
    top = lh + gap if col_labels else 0
    left = 0
    if row_labels:
        left = max(int(font.getlength(str(t))) for t in row_labels) + 2 * gap
    width = left + sum(col_w) + gap * (ncols + 1)
    height = top + sum(row_h) + gap * (len(rows) + 1)
    canvas = Image.new("RGB", (width, height), tuple(background))
    draw = ImageDraw.Draw(canvas)
    y = top + gap
    boxes: list[list[tuple[int, int, int, int] | None]] = [[None] * ncols for _ in imgs]
    for ri, r in enumerate(imgs):
        x = left + gap
        for ci, c in enumerate(r):
            if c is not None:
                ox, oy = (col_w[ci] - c.shape[1]) // 2, (row_h[ri] - c.shape[0]) // 2
                canvas.paste(Image.fromarray(c), (x + ox, y + oy))
                boxes[ri][ci] = (x + ox, y + oy, x + ox + c.shape[1], y + oy + c.shape[0])
            x += col_w[ci] + gap
        if row_labels and ri < len(row_labels):
            draw.text((gap, y + row_h[ri] // 2 - lh // 2), str(row_labels[ri]), fill=LABEL_COLOR, font=font)
        y += row_h[ri] + gap
    if col_labels:
        x = left + gap
        for ci, w in enumerate(col_w):
            if ci < len(col_labels) and col_labels[ci]:
                text = str(col_labels[ci])
                draw.text((x + (w - int(font.getlength(text))) // 2, gap // 2), text, fill=LABEL_COLOR, font=font)
            x += w + gap
    image = np.asarray(canvas)
    return (image, boxes) if return_boxes else image


def save_png(image, path) -> Path:
    """Write ``image`` as an RGB PNG (parent folders created); returns the path."""
    import io

    from PIL import Image

    from .data.atomic import atomic_write_bytes

    path = Path(path)
    buf = io.BytesIO()
    Image.fromarray(to_uint8_rgb(image)).save(buf, format="PNG")
    atomic_write_bytes(path, buf.getvalue())
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)  # a figure is for sharing: the usual permissions, not the temp file's
    return path


def look_at_cam2world(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) camera -> world for a camera at ``eye`` looking at ``target`` (world frame, metres),
    OpenCV camera axes (x right, y down, z forward), image up along ``up``."""
    eye, target, up = (np.asarray(v, np.float64).reshape(3) for v in (eye, target, up))
    z = target - eye
    if np.linalg.norm(z) < 1e-9:
        raise ParameterError("look_at_cam2world: eye and target coincide")
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking along up: any horizontal x
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye
    return m


def side_view_cam2world(target_world, camera_center_world, distance: float = 2.5, angle_deg: float = 90.0,
                        height: float = 0.3, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Pose of a side-view camera: the horizontal direction from the (Kinect) camera to the
    target turned by ``angle_deg`` about ``up``, ``distance`` metres from the target, ``height``
    metres above it, looking at it. World frame, OpenCV camera axes; (4, 4)."""
    t = np.asarray(target_world, np.float64).reshape(3)
    c = np.asarray(camera_center_world, np.float64).reshape(3)
    u = np.asarray(up, np.float64).reshape(3)
    u = u / np.linalg.norm(u)
    d = t - c
    d -= u * (d @ u)
    if np.linalg.norm(d) < 1e-6:
        d = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    d /= np.linalg.norm(d)
    a = np.radians(angle_deg)
    # Rodrigues about the up axis (d is perpendicular to it)
    rotated = d * np.cos(a) + np.cross(u, d) * np.sin(a)
    eye = t - rotated * float(distance) + u * float(height)
    return look_at_cam2world(eye, t, u)


def pixel_variance(image) -> float:
    """Variance of the pixel values of an image (0 for a blank one)."""
    return float(np.var(to_uint8_rgb(image).astype(np.float64)))
