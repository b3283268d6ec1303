"""Opening the scene's dataset from the settings' paths: the one thing both the settings
(``properties``: the recording search field) and the operators (``common``) need, kept below
both so that neither imports the other's module to get it.

The engine (``core``) is imported when a function runs, not when the extension is enabled.
"""
from __future__ import annotations

import bpy


def abspath(path: str) -> str:
    """A path from a property, with Blender's ``//`` (relative to the .blend) resolved."""
    return bpy.path.abspath(path) if path else ""


UNSAVED_OUTPUT = "fz_fit_output"  # under the home folder: where ``//`` outputs go before the .blend is saved


def output_path(path: str) -> str:
    """An output path from a property: ``//`` is the .blend's folder once it is saved; before
    that ``~/fz_fit_output/`` (not the working folder, which depends on how Blender started)."""
    import os

    if path.startswith("//") and not bpy.data.filepath:
        return os.path.join(os.path.expanduser("~"), UNSAVED_OUTPUT, path[2:])
    return abspath(path)


def open_dataset(root: str):
    """``ProxDataset`` of ``root`` (a PROX-layout folder). Raises the engine's ``FZError``."""
    from ..core.data.prox import ProxDataset
    from ..core.errors import ParameterError

    if not root or not root.strip():
        raise ParameterError("set the data root (a folder in PROX's layout) in the FZ Fit panel")
    return ProxDataset(abspath(root))


def open_dataset_quiet(root: str):
    """``open_dataset`` that returns None instead of raising (for UI callbacks)."""
    try:
        return open_dataset(root)
    except Exception:
        return None
