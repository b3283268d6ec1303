"""Record3D's ``.r3d`` export (an iPhone or iPad with LiDAR) as a plain capture folder.

An ``.r3d`` file is a zip archive: ``metadata`` (JSON: ``w``, ``h`` the RGB size, ``dw``, ``dh``
the depth size, ``K`` the RGB intrinsics as 9 numbers in column-major order, ``fps``, camera
poses), and per frame ``rgbd/<i>.jpg`` and ``rgbd/<i>.depth`` (LZFSE-compressed float32 metres,
``dh`` x ``dw``, registered to the RGB image at a lower resolution). Decompressed with the
``lzfse`` package; nothing in the archive is executed or unpickled.
"""
from __future__ import annotations

import re
import zipfile
from pathlib import Path

import numpy as np

from ..data.atomic import atomic_write_bytes, atomic_write_json
from ..errors import InputFileError, ParameterError

MAX_MEMBER_BYTES = 64 * 1024 * 1024  # a frame's jpg or compressed depth is well under 1 MB
_FRAME = re.compile(r"^rgbd/(\d+)\.(jpg|depth)$")


def _member(z: zipfile.ZipFile, name: str, path: Path) -> bytes:
    info = z.getinfo(name)
    if info.file_size > MAX_MEMBER_BYTES:
        raise InputFileError(path, f"{name}: {info.file_size} bytes, too large for a frame")
    return z.read(name)


def r3d_to_plain(path, out) -> int:
    """Unpack the ``.r3d`` file ``path`` into the plain capture folder ``out`` (``color/*.jpg``,
    ``depth/*.npy``, ``intrinsics.json``); returns the number of frames. ``InputFileError``
    naming the file when it is not such an archive or a frame is broken."""
    import json

    path, out = Path(path), Path(out)
    try:
        import lzfse
    except ImportError as e:
        raise ParameterError(f"reading .r3d files needs the lzfse package ({e}): pip install lzfse") from e
    if not path.is_file():
        raise InputFileError(path, "file not found")
    try:
        z = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as e:
        raise InputFileError(path, f"not a Record3D .r3d file (not a zip archive: {e})") from e
    with z:
        names = set(z.namelist())
        if "metadata" not in names:
            raise InputFileError(path, "not a Record3D .r3d file (no 'metadata' inside)")
        try:
            meta = json.loads(_member(z, "metadata", path).decode("utf-8"))
            w, h, dw, dh = (int(meta[k]) for k in ("w", "h", "dw", "dh"))
            K = np.asarray(meta["K"], dtype=np.float64).reshape(3, 3).T  # stored column-major
        except (KeyError, TypeError, ValueError, UnicodeDecodeError) as e:
            raise InputFileError(path, f"metadata: missing or malformed key ({e})") from e
        if min(w, h, dw, dh) <= 0 or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise InputFileError(path, "metadata: image sizes and K must be positive and finite")
        frames = sorted({int(m.group(1)) for n in names if (m := _FRAME.match(n))})
        frames = [i for i in frames if f"rgbd/{i}.jpg" in names and f"rgbd/{i}.depth" in names]
        if not frames:
            raise InputFileError(path, "no frames (rgbd/<i>.jpg with rgbd/<i>.depth) inside")
        atomic_write_json(out / "intrinsics.json", {
            "comment": f"from {path.name} (Record3D): RGB {w}x{h}, depth {dw}x{dh} registered to it",
            "color": {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": w, "height": h}})
        for i in frames:
            atomic_write_bytes(out / "color" / f"{i:06d}.jpg", _member(z, f"rgbd/{i}.jpg", path))
            try:
                raw = lzfse.decompress(_member(z, f"rgbd/{i}.depth", path))
            except Exception as e:  # the binding raises its own error type on a broken stream
                raise InputFileError(path, f"rgbd/{i}.depth: cannot decompress ({e})") from e
            if len(raw) != dw * dh * 4:
                raise InputFileError(path, f"rgbd/{i}.depth: {len(raw)} bytes, expected {dw}x{dh} float32")
            depth = np.frombuffer(raw, dtype=np.float32).reshape(dh, dw)
            import io

            buf = io.BytesIO()
            np.save(buf, depth, allow_pickle=False)
            atomic_write_bytes(out / "depth" / f"{i:06d}.npy", buf.getvalue())
    return len(frames)
