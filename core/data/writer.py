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
from pathlib import Path

import numpy as np

from ..errors import FitError, FZError, InputFileError, ParameterError
from .atomic import atomic_write_bytes, atomic_write_text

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
    """True when all three result files of the frame exist."""
    return all(p.is_file() for p in fit_paths(out_root, recording, frame).values())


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
    out = {}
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


def _mesh_bytes(vertices_world: np.ndarray, faces: np.ndarray) -> bytes:
    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices_world, faces=faces, process=False, validate=False)
    return mesh.export(file_type="ply", encoding="binary")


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
    ``ParameterError`` on wrong shapes, and ``FZError`` naming the file when a result exists
    and ``overwrite`` is False, or when a file cannot be written (files of this frame written
    by the failed call are removed again).
    """
    paths = fit_paths(out_root, recording, frame)
    if not isinstance(params, dict):
        raise ParameterError("params must be a dict of arrays")
    arrays = {str(k): _to_numpy(str(k), v) for k, v in params.items()}
    verts, faces = _check_mesh(vertices_world, faces)
    payloads = {  # serialise everything before touching the disk
        "mesh": _mesh_bytes(verts, faces),
        "metrics": json.dumps(_json_safe(dict(metrics or {})), indent=2, allow_nan=False) + "\n",
        "pkl": pickle.dumps(_prox_dict(arrays, body_model_name), protocol=pickle.HIGHEST_PROTOCOL),
    }
    existing = [p for p in paths.values() if p.exists()]
    if existing and not overwrite:
        raise FZError(f"{existing[0]}: a result already exists (use overwrite to replace it, or resume to skip it)")
    if paths["pkl"].exists():
        paths["pkl"].unlink()  # the 'done' marker goes first, comes back last
    _write_all(paths, payloads)
    return paths


def _write_all(paths: dict[str, Path], payloads: dict) -> None:
    """Write mesh, metrics, then pkl; on failure remove what this call wrote and raise FZError."""
    written = []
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


def read_fit(path) -> dict:
    """Load a ``000.pkl`` written by ``write_fit`` (or by PROX) as a dict.

    ``path`` is the pkl file or its ``results/<frame>`` folder. ``InputFileError`` naming
    the file when it is missing or unreadable.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "000.pkl"
    if not path.is_file():
        raise InputFileError(path, "file not found")
    try:
        with open(path, "rb") as f:
            data = pickle.load(f)
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError) as e:
        raise InputFileError(path, f"cannot read the fit ({e})") from e
    if not isinstance(data, dict):
        raise InputFileError(path, f"expected a dict, got {type(data).__name__}")
    return data


def read_fit_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """A ``000.ply`` from ``write_fit`` -> ((V, 3) float32 world-frame metres, (F, 3) int64),
    vertex order as written."""
    from .prox import read_mesh_file

    return read_mesh_file(path)
