"""Where the engine keeps caches and finds its shipped assets.

The cache lives outside the repository: ``$FZ_CACHE_DIR`` if set, else ``~/.cache/fz_fit``.
Inside Blender the extension points it at its user folder with ``set_cache_dir``.
"""
from __future__ import annotations

import os
from pathlib import Path

ASSETS_DIR = Path(__file__).resolve().parent.parent / "assets"
_cache_dir: list[Path | None] = [None]


def cache_dir() -> Path:
    """The engine's cache folder (created on first use)."""
    path = _cache_dir[0] or Path(os.environ.get("FZ_CACHE_DIR", Path.home() / ".cache" / "fz_fit"))
    path.mkdir(parents=True, exist_ok=True)
    return path


def set_cache_dir(path) -> None:
    """Use ``path`` as the cache folder from now on (e.g. Blender's extension user folder)."""
    _cache_dir[0] = Path(path)


def asset_path(name: str) -> Path:
    """Path of a shipped asset in ``assets/`` (it may not exist: callers check)."""
    return ASSETS_DIR / name
