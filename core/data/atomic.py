"""Atomic file writes: a reader sees either the old file or the complete new one, never a
partial file, even if the process dies while writing.

Each write goes to a temporary file in the target's folder (same file system), is flushed
and fsync'ed, then renamed over the target with ``os.replace``. The file gets the permissions
an ordinary ``open()`` would give it (0666 less the umask, e.g. 0644), not the 0600 of a
temporary file, so results folders stay readable by the group like Blender's own files.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path


def _file_mode() -> int:
    """0666 less the process's umask (read without changing it for other threads: a thread-safe
    read of the umask needs /proc; else the common 022 is assumed)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    return 0o644


def _fsync_dir(folder: Path) -> None:
    """Make the rename durable where the OS allows opening a folder (not on Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (creating the parent folders); returns the path.

    On any failure the temporary file is removed, ``path`` is left as it was, and the error
    propagates.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if os.name == "posix":
            os.chmod(tmp, _file_mode())
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(path.parent)
    return path


def atomic_write_text(path, text: str, encoding: str = "utf-8") -> Path:
    """Write a string atomically (see ``atomic_write_bytes``)."""
    return atomic_write_bytes(path, text.encode(encoding))


def atomic_write_json(path, obj, indent: int = 2) -> Path:
    """Write ``obj`` as JSON atomically. NaN/inf are refused (``ValueError``) since JSON has
    no such numbers; the file is then not touched."""
    text = json.dumps(obj, indent=indent, allow_nan=False, sort_keys=False) + "\n"
    return atomic_write_text(path, text)
