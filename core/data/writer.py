"""Writing fits in PROX's result layout.

::

    <out>/<rec>/results/<frame>/000.pkl   PROX's keys + ``body_model`` + ``model_params``
    <out>/<rec>/meshes/<frame>/000.ply    fitted body, world frame, the model's vertex order
    <out>/<rec>/metrics/<frame>.json      per-frame metrics, timings, flags

Every file is written atomically; the pkl is written last, so a frame whose pkl exists is
complete. Nothing is written when a parameter or vertex is not finite.
"""
from __future__ import annotations

import json
import math
import pickle
from typing import Any, cast
from pathlib import Path

import numpy as np

from ..errors import FitError, FZError, InputFileError, ParameterError
from .atomic import atomic_write_bytes, atomic_write_text
from .file_bytes import encode_ply

# PROX's result keys and their shapes (SMPL-X, 12 hand PCA components, VPoser 32-d code).
PROX_SHAPES: dict[str, tuple[int, ...]] = {
    "camera_rotation": (1, 3, 3),
    "camera_translation": (1, 3),
    "betas": (1, 10),
    "global_orient": (1, 3),
    "transl": (1, 3),
    "left_hand_pose": (1, 12),
    "right_hand_pose": (1, 12),
    "jaw_pose": (1, 3),
    "leye_pose": (1, 3),
    "reye_pose": (1, 3),
    "expression": (1, 10),
    "body_pose": (1, 63),
    "pose_embedding": (1, 32),
}
_CAMERA_KEYS = ("camera_rotation", "camera_translation")


def fit_paths(out_root, recording: str, frame: str) -> dict[str, Path]:
    """{'pkl', 'mesh', 'metrics'}: the three files of one fitted frame."""
    for what, name in (("recording", recording), ("frame", frame)):
        if not isinstance(name, str) or not name or Path(name).name != name or name in (".", ".."):
            raise ParameterError(f"{what} name {name!r} is not a plain file name")
    rec = Path(out_root) / recording
    return {
        "pkl": rec / "results" / frame / "000.pkl",
        "mesh": rec / "meshes" / frame / "000.ply",
        "metrics": rec / "metrics" / f"{frame}.json",
    }


def is_done(out_root, recording: str, frame: str) -> bool:
    """True when the frame holds a complete successful fit: its metrics JSON says
    ``"status": "ok"`` and its pkl and ply exist. A failed frame (only its JSON, status
    ``failed``) or the leftovers of an interrupted write are not done."""
    paths = fit_paths(out_root, recording, frame)
    if not (paths["pkl"].is_file() and paths["mesh"].is_file()):
        return False
    return frame_status(out_root, recording, frame) == "ok"


def frame_status(out_root, recording: str, frame: str) -> str | None:
    """The ``status`` of a frame's metrics JSON (``"ok"``, ``"failed"``), or None when there is
    no readable metrics JSON."""
    from .calibration import read_json

    try:
        record = read_json(fit_paths(out_root, recording, frame)["metrics"], max_bytes=16 * 1024 * 1024)
    except FZError:
        return None
    status = record.get("status") if isinstance(record, dict) else None
    return status if isinstance(status, str) else None


def remove_fit(out_root, recording: str, frame: str, keep_metrics: bool = False) -> None:
    """Delete a frame's result files, the pkl (the 'done' marker) first; missing ones are fine.
    ``keep_metrics``: leave the metrics JSON (it is about to be replaced atomically)."""
    paths = fit_paths(out_root, recording, frame)
    for key in ("pkl", "mesh") + (() if keep_metrics else ("metrics",)):
        try:
            paths[key].unlink()
        except FileNotFoundError:
            pass
        except OSError as e:
            raise FZError(f"{paths[key]}: cannot remove the old result ({e})") from e


class ResultExists(FZError):
    """A frame already holds a complete fit and the call was not asked to replace it."""


def _to_numpy(name: str, value) -> np.ndarray:
    if hasattr(value, "detach"):  # a torch tensor, without importing torch
        value = value.detach().cpu().numpy()
    try:
        arr = np.asarray(value, dtype=np.float32)
    except (TypeError, ValueError):
        raise ParameterError(f"parameter '{name}' is not numeric") from None
    if not np.all(np.isfinite(arr)):
        raise FitError(f"parameter '{name}' has non-finite values; not writing the fit")
    return arr


def _prox_dict(params: dict[str, np.ndarray], body_model_name: str) -> dict:
    """PROX's keys (the model's values where it has them, zeros of PROX's shapes where not,
    the identity camera), plus ``body_model`` and ``model_params``."""
    out: dict[str, Any] = {}
    for key, shape in PROX_SHAPES.items():
        if key in params and key not in _CAMERA_KEYS:
            out[key] = params[key].reshape(1, -1)
        else:
            out[key] = np.zeros(shape, dtype=np.float32)
    out["camera_rotation"] = np.eye(3, dtype=np.float32)[None]
    out["body_model"] = str(body_model_name)
    out["model_params"] = {k: v.copy() for k, v in params.items()}
    return out


def _json_safe(value):
    """Metrics to plain JSON: numpy scalars/arrays to numbers/lists, NaN/inf to None."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, Path):
        return str(value)
    raise ParameterError(f"metric value of type {type(value).__name__} cannot be written to JSON")


def _check_mesh(vertices_world, faces) -> tuple[np.ndarray, np.ndarray]:
    verts = _to_numpy("vertices_world", vertices_world)
    if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) == 0:
        raise ParameterError(f"vertices_world has shape {verts.shape}, expected (V, 3)")
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise ParameterError(f"faces has shape {faces.shape} and dtype {faces.dtype}, expected (F, 3) integers")
    if faces.size and (faces.min() < 0 or faces.max() >= len(verts)):
        raise ParameterError(f"faces index vertices outside 0..{len(verts) - 1}")
    return verts, faces.astype(np.int64)


def write_fit(out_root, recording: str, frame: str, params: dict, vertices_world, faces,
              metrics: dict, body_model_name: str, overwrite: bool = False) -> dict[str, Path]:
    """Write one fitted frame; returns the paths written (see ``fit_paths``).

    params: the model's parameters, name -> array (``(1, n)`` or ``(n,)``; torch tensors are
    accepted), in the frame the fit used. vertices_world: (V, 3) metres, world frame, the
    body model's vertex order. faces: (F, 3) int. metrics: JSON-able values (NaN/inf become
    null). body_model_name: e.g. ``"anny"`` or ``"smplx"``.

    Raises ``FitError`` (nothing written) when a parameter or vertex is not finite,
    ``ParameterError`` on wrong shapes, ``ResultExists`` (an ``FZError`` naming the file) when
    the frame holds a complete fit (``is_done``) and ``overwrite`` is False, and ``FZError``
    naming the file when a file cannot be written (files of this frame written by the failed
    call are removed again). The leftovers of a failed or interrupted fit (a failed metrics JSON,
    a mesh without pkl) are replaced without ``overwrite``: they are not a result.
    """
    paths = fit_paths(out_root, recording, frame)
    if not isinstance(params, dict):
        raise ParameterError("params must be a dict of arrays")
    arrays = {str(k): _to_numpy(str(k), v) for k, v in params.items()}
    verts, faces = _check_mesh(vertices_world, faces)
    payloads = {  # serialise everything before touching the disk
        "mesh": encode_ply(verts, faces),
        "metrics": json.dumps(_json_safe(dict(metrics or {})), indent=2, allow_nan=False) + "\n",
        "pkl": pickle.dumps(_prox_dict(arrays, body_model_name), protocol=pickle.HIGHEST_PROTOCOL),
    }
    if not overwrite and is_done(out_root, recording, frame):
        raise ResultExists(f"{paths['pkl']}: a result already exists (use overwrite to replace it, or resume to skip it)")
    remove_fit(out_root, recording, frame, keep_metrics=True)  # the 'done' marker goes first, comes back last
    _write_all(paths, payloads)
    return paths


def _write_all(paths: dict[str, Path], payloads: dict) -> None:
    """Write mesh, metrics, then pkl; on failure remove what this call wrote and raise FZError."""
    written: list[Path] = []
    for key in ("mesh", "metrics", "pkl"):
        data = payloads[key]
        try:
            if isinstance(data, str):
                atomic_write_text(paths[key], data)
            else:
                atomic_write_bytes(paths[key], data)
        except OSError as e:
            for p in written:
                try:
                    p.unlink()
                except OSError:
                    pass
            raise FZError(f"{paths[key]}: cannot write ({e})") from e
        written.append(paths[key])


# What a results pickle may refer to: numpy's array / dtype rebuilders (numpy 1 and 2 names) and
# the bytes helper of protocol-2 pickles. Anything else (os.system, builtins.eval, a class of
# some package...) means the file is not a results file, and it is refused before it can run.
_PICKLE_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),
    ("numpy", "ndarray"), ("numpy", "dtype"), ("_codecs", "encode"),
}
MAX_RESULT_BYTES = 64 * 1024 * 1024  # a results pkl is a few kB; refuse anything huge up front
_ARRAY_KINDS = "biuf"  # booleans, integers, floats: PROX's keys and the model's parameters


class NotAResultsFile(InputFileError):
    """A file in a results folder that is not a fit ``write_fit`` (or PROX) wrote."""

    def __init__(self, path, problem: str):
        super().__init__(path, f"not a results file ({problem})")


def _numpy_global(module: str, name: str):
    import importlib
    import warnings

    for mod in (module, module.replace("numpy._core", "numpy.core"), module.replace("numpy.core", "numpy._core")):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)  # numpy 2's numpy.core alias
                return getattr(importlib.import_module(mod), name)
        except (ImportError, AttributeError):
            continue
    raise pickle.UnpicklingError(f"{module}.{name} is not available in this numpy")


class _ResultUnpickler(pickle.Unpickler):
    """Unpickles plain data only: dicts, lists, tuples, strings, numbers and numpy arrays.
    ``find_class`` admits the names of ``_PICKLE_GLOBALS`` and nothing else, so no reduce of a
    planted file can reach a callable that does something."""

    def find_class(self, module, name):
        if (module, name) in _PICKLE_GLOBALS:
            if module == "_codecs":
                import codecs

                return codecs.encode
            return _numpy_global(module, name)
        raise pickle.UnpicklingError(f"it refers to {module}.{name}")

    def persistent_load(self, pid):
        raise pickle.UnpicklingError("it refers to an external object")


def _check_plain(value, path: Path, where: str, depth: int = 0) -> None:
    """Only the value types a results dict holds, at most a few levels deep."""
    if depth > 8:
        raise NotAResultsFile(path, f"{where} is nested too deeply")
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in _ARRAY_KINDS:
            raise NotAResultsFile(path, f"{where} is an array of {value.dtype}")
    elif isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                raise NotAResultsFile(path, f"{where} has a key of type {type(k).__name__}")
            _check_plain(v, path, f"{where}.{k}" if where else k, depth + 1)
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_plain(v, path, f"{where}[{i}]", depth + 1)
    elif not (value is None or isinstance(value, (bool, int, float, str, bytes, np.generic))):
        raise NotAResultsFile(path, f"{where} is a {type(value).__name__}")


def read_fit(path) -> dict:
    """Load a ``000.pkl`` written by ``write_fit`` (or by PROX) as a dict, without running code.

    ``path`` is the pkl file or its ``results/<frame>`` folder. The pickle is read by a
    restricted unpickler that builds numpy arrays (bool / int / float), dicts, lists, strings and
    numbers only. ``InputFileError`` naming the file when it is missing or unreadable;
    ``NotAResultsFile`` (an ``InputFileError``: "not a results file (...)") when it refers to
    anything else, e.g. a planted payload, which is then never called.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "000.pkl"
    if not path.is_file():
        raise InputFileError(path, "file not found")
    try:
        size = path.stat().st_size
        if size > MAX_RESULT_BYTES:
            raise NotAResultsFile(path, f"{size} bytes, a results file has a few kB")
        with open(path, "rb") as f:
            data = _ResultUnpickler(f).load()
    except pickle.UnpicklingError as e:
        raise NotAResultsFile(path, str(e)) from None
    except (OSError, EOFError, ValueError, TypeError, IndexError, KeyError, MemoryError, RecursionError) as e:
        raise InputFileError(path, f"cannot read the fit ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict):
        raise NotAResultsFile(path, f"expected a dict, got {type(data).__name__}")
    _check_plain(data, path, "")
    return data


def read_fit_params(path) -> dict[str, np.ndarray]:
    """The model's parameters of a fit (``model_params`` of ``read_fit``): name -> (1, n) float32,
    finite. ``NotAResultsFile`` / ``InputFileError`` naming the file otherwise."""
    path = Path(path)
    fit = read_fit(path)
    raw = fit.get("model_params")
    if not isinstance(raw, dict) or not raw:
        raise NotAResultsFile(path / "000.pkl" if path.is_dir() else path, "no 'model_params' dict")
    out = {}
    for k, v in raw.items():
        arr = np.asarray(v)
        if not isinstance(v, np.ndarray) or arr.dtype.kind not in "iuf" or arr.size == 0 or not np.all(np.isfinite(arr)):
            raise NotAResultsFile(path, f"model_params.{k} is not a finite numeric array")
        out[k] = arr.astype(np.float32).reshape(1, -1)
    return out


def read_fit_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """A ``000.ply`` from ``write_fit`` -> ((V, 3) float32 world-frame metres, (F, 3) int64),
    vertex order as written."""
    from .prox import read_mesh_file

    return read_mesh_file(path)
