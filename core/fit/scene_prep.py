"""Everything a fit needs from a scene, computed once per scene (and camera) and cached.

* ``sdf``: the scene's signed distance grid (world frame, metres, negative inside furniture):
  the dataset's ``sdf/`` grid when present, else ``cached_scene_sdf`` in the engine's cache;
  ``sdf_lookup`` reads it by trilinear interpolation (border padding), differentiably.
* contact data: scene vertices, their normals and a k-d tree over them (PROX-D contact term);
* ``raycaster``: scene mesh + room box (four walls and a ceiling) for the truncated shadow
  volume and for scene occlusion of body vertices;
* ``floor_z``: the floor height (world z, metres), a low percentile of the scene vertices' z;
* ``warnings``: ``check_mesh`` findings; ``flags`` gets ``scene_mesh_holes`` when the mesh is not
  watertight (a flag, never an error).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch

from ..errors import ParameterError
from .camera import Camera

if TYPE_CHECKING:
    from ..data.types import Calibration
    from ..geometry.grid import DenseGrid
    from ..geometry.nearest import NearestIndex
    from ..geometry.raycast import RayCaster

log = logging.getLogger(__name__)

_CACHE: dict = {}


@dataclass(eq=False)
class ScenePrep:
    """Per-scene precomputed data. All world frame, metres.

    name: scene name. vertices (V, 3) float32, faces (F, 3) int64, normals (V, 3) float32 unit.
    camera: the colour camera (intrinsics + cam2world). sdf: ``DenseGrid`` signed distances.
    nearest: ``NearestIndex`` over ``vertices``. raycaster: ``RayCaster`` (scene + room box).
    floor_z: float. bounds: ((3,), (3,)) scene AABB. calibration: the dataset's
    ``Calibration`` or None (used to turn full depth images into points). timings: seconds.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    camera: Camera
    sdf: DenseGrid
    nearest: NearestIndex
    raycaster: RayCaster
    floor_z: float
    bounds: tuple
    calibration: Calibration | None = None
    warnings: list = field(default_factory=list)
    flags: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    _t: dict = field(default_factory=dict, repr=False)

    def sdf_lookup(self, points: torch.Tensor) -> torch.Tensor:
        """Scene SDF at ``points`` (..., 3) torch, world frame -> (...) metres; trilinear,
        border-clamped, differentiable w.r.t. the points."""
        return self.sdf.lookup(points)

    def sdf_np(self, points) -> np.ndarray:
        """Numpy SDF lookup: (N, 3) -> (N,) float64 metres."""
        return self.sdf(np.asarray(points, np.float64).reshape(-1, 3))

    def normals_t(self, dtype=torch.float32) -> torch.Tensor:
        """(V, 3) scene vertex normals as a torch tensor (cached)."""
        key = ("normals", dtype)
        if key not in self._t:
            self._t[key] = torch.as_tensor(self.normals, dtype=dtype)
        return self._t[key]

    def mesh_raycaster(self) -> RayCaster | None:
        """A ``RayCaster`` over the scene mesh alone, without the room box (whose walls are a
        guess, not geometry); built on first use and kept. None for a scene without faces."""
        if "mesh_raycaster" not in self._t:
            from ..geometry.raycast import RayCaster

            ok = len(self.faces) > 0
            self._t["mesh_raycaster"] = RayCaster(self.vertices, self.faces) if ok else None
        return self._t["mesh_raycaster"]

    def inside_bounds(self, point, margin: float = 1.0) -> bool:
        """True when ``point`` (3,) is inside the scene AABB grown by ``margin`` metres."""
        lo, hi = self.bounds
        p = np.asarray(point, np.float64).reshape(3)
        return bool(np.all(p >= lo - margin) and np.all(p <= hi + margin))


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False, validate=False)
    n = np.asarray(mesh.vertex_normals, np.float64)
    n = np.nan_to_num(n)
    return n.astype(np.float32)


def _sdf_grid(scene, sdf_dim: int, cache_dir):
    from ..geometry.grid import DenseGrid
    from ..geometry.sdf import cached_scene_sdf

    if scene.sdf is not None:
        return DenseGrid(scene.sdf.values, scene.sdf.grid_min, scene.sdf.grid_max), "dataset"
    if cache_dir is None:
        from ..paths import cache_dir as _cd

        cache_dir = _cd() / "scene_sdf"
    return cached_scene_sdf(scene.vertices, scene.faces, cache_dir, dim=int(sdf_dim)), "computed"


def prepare_scene(scene, camera: Camera | None = None, calibration=None, sdf_dim: int = 128,
                  cache_dir=None, use_cache: bool = True) -> ScenePrep:
    """Build (or reuse, per process) the ``ScenePrep`` of a ``core.data.Scene``.

    camera: the colour camera; default: from ``calibration`` (or PROX's intrinsics) and
    ``scene.cam2world``. sdf_dim: grid size when the SDF has to be computed. cache_dir: where
    computed SDFs are kept (default: ``<cache>/scene_sdf``).
    """
    from ..fit.shadow_volume import tsv_raycaster
    from ..geometry.nearest import NearestIndex
    from ..geometry.sdf import as_mesh_arrays, check_mesh

    if camera is None:
        camera = (Camera.from_calibration(calibration, scene.cam2world) if calibration is not None
                  else Camera.prox_default(scene.cam2world))
    v64, f = as_mesh_arrays(scene.vertices, scene.faces)
    if len(f) == 0:
        raise ParameterError(f"scene '{scene.name}': the mesh has no faces")
    key = (scene.name, str(getattr(scene, "path", "")), len(v64), len(f), float(v64.sum()),
           tuple(np.round(camera.cam2world.reshape(-1), 6)), int(sdf_dim))
    if use_cache and key in _CACHE:
        return _CACHE[key]
    timings = {}
    t0 = time.perf_counter()
    warnings = check_mesh(v64, f)
    flags = ["scene_mesh_holes"] if any("holes" in w for w in warnings) else []
    for w in warnings:
        log.warning("scene %s: %s", scene.name, w)
    timings["check_mesh"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    sdf, source = _sdf_grid(scene, sdf_dim, cache_dir)
    timings["sdf"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    verts = v64.astype(np.float32)
    normals = _vertex_normals(v64, f)
    nearest = NearestIndex(v64)
    timings["contact"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    raycaster = tsv_raycaster(v64, f, extra_points=camera.center_world[None])
    timings["raycaster"] = time.perf_counter() - t0
    floor_z = float(np.percentile(v64[:, 2], 1.0))
    prep = ScenePrep(name=scene.name, vertices=verts, faces=f, normals=normals, camera=camera, sdf=sdf,
                     nearest=nearest, raycaster=raycaster, floor_z=floor_z,
                     bounds=(v64.min(0), v64.max(0)), calibration=calibration, warnings=warnings,
                     flags=flags, timings=timings)
    prep.timings["sdf_source"] = source
    if use_cache:
        _CACHE[key] = prep
    return prep

