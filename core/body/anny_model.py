"""Anny (NAVER, Apache-2.0, MakeHuman-based) behind the ``BodyModel`` interface.

Anny's own frame is z up, -y forward, +x the body's left; its wrapper rotates it into the
canonical frame (y up, +z forward, +x left) so both body models look alike to the fitter.

* Shape: the six phenotype parameters (gender, age, muscle, weight, height, proportions),
  each in [0, 1] with 0.5 the mean; ``betas = phenotype - 0.5`` so zero betas = mean shape.
* Pose: axis-angle rotations of the ~23 major bones (``ANNY_BODY_JOINTS``), in world-aligned
  axes at rest (Anny's ``local-ref`` parameterisation, re-expressed in the canonical frame),
  so a rotation about +x bends a knee the same way in Anny as in SMPL-X. Toes, fingers,
  twist bones, eyes stay at rest.
* Topology: by default Anny's decimated ``notoes_collapse10pc`` mesh (1229 vertices), which
  keeps optimisation fast on a CPU; ``topology="default"`` gives the full 13.7k-vertex mesh.
* BODY_25 keypoints: Anny's COCO-WholeBody regressor (23 points) transferred onto the chosen
  topology (``build_assets.py``), plus neck = mid-shoulders and mid-hip = mid-hips.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np
import torch

from .. import paths
from ..errors import InputFileError
from .base import BODY25_NAMES, BodyModel, BodyOutput
from .rotations import axis_angle_to_matrix

DEFAULT_TOPOLOGY = "notoes_collapse10pc"

# (our joint name, Anny bone) in body_pose order. Names follow SMPL-X where one exists.
ANNY_BODY_JOINTS = [
    ("left_hip", "upperleg01.L"),
    ("right_hip", "upperleg01.R"),
    ("spine1", "spine05"),
    ("left_knee", "lowerleg01.L"),
    ("right_knee", "lowerleg01.R"),
    ("spine2", "spine04"),
    ("left_ankle", "foot.L"),
    ("right_ankle", "foot.R"),
    ("spine3", "spine03"),
    ("spine4", "spine02"),
    ("spine5", "spine01"),
    ("neck", "neck01"),
    ("left_collar", "clavicle.L"),
    ("right_collar", "clavicle.R"),
    ("head", "head"),
    ("left_shoulder", "upperarm01.L"),
    ("right_shoulder", "upperarm01.R"),
    ("left_elbow", "lowerarm01.L"),
    ("right_elbow", "lowerarm01.R"),
    ("left_wrist", "wrist.L"),
    ("right_wrist", "wrist.R"),
    ("neck2", "neck02"),
    ("neck3", "neck03"),
]

PHENOTYPES = ["gender", "age", "muscle", "weight", "height", "proportions"]

# Anny frame -> canonical frame: (x, y, z) -> (x, z, -y).
ANNY_TO_CANONICAL = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

# COCO labels of Anny's regressor -> BODY_25 names (neck and mid_hip are derived).
_COCO_TO_BODY25 = {
    "nose": "nose", "left_eye": "left_eye", "right_eye": "right_eye", "left_ear": "left_ear",
    "right_ear": "right_ear", "left_shoulder": "left_shoulder", "right_shoulder": "right_shoulder",
    "left_elbow": "left_elbow", "right_elbow": "right_elbow", "left_wrist": "left_wrist",
    "right_wrist": "right_wrist", "left_hip": "left_hip", "right_hip": "right_hip",
    "left_knee": "left_knee", "right_knee": "right_knee", "left_ankle": "left_ankle",
    "right_ankle": "right_ankle", "left_big_toe": "left_big_toe", "right_big_toe": "right_big_toe",
    "left_small_toe": "left_small_toe", "right_small_toe": "right_small_toe",
    "left_heel": "left_heel", "right_heel": "right_heel",
}

# Dominant-bone groups used for the contact / masking vertex sets.
_PART_BONES = {
    "legs": ("upperleg", "lowerleg", "foot", "toe"),
    "thighs": ("upperleg",),
    "feet": ("foot", "toe"),
    "hands": ("wrist", "finger", "metacarpal"),
    "head": ("head", "eye", "neck03"),
}


def anny_cache_dir():
    """Anny's model cache, inside the engine's cache folder (outside the repository)."""
    return paths.cache_dir() / "anny"


def build_anny(topology: str = DEFAULT_TOPOLOGY, progress=None):
    """Construct the raw ``anny.Anny`` model (float32). The first call builds Anny's cache
    (about a minute); later calls take a second or two. ``progress(msg)`` is told about it."""
    try:
        import anny
        import anny.paths
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError("the 'anny' package is required for the default body model (pip install anny)") from exc
    cache = anny_cache_dir()
    anny.paths.set_anny_cache_path(cache)
    os.environ.setdefault("ANNY_CACHE_DIR", str(cache))
    first = not any(cache.glob("**/*")) if cache.exists() else True
    if progress and first:
        progress(f"building Anny's model cache in {cache} (first run, about a minute)")
    t0 = time.time()
    topo = "default" if topology == "default" else topology
    # torch skinning: faster than warp's on a CPU for one body (7.2 vs 8.8 ms forward + backward,
    # measured with benchmarks/bench_body_models.py); warp is still needed once, to build the cache
    kwargs = {"skinning_method": "lbs"}
    model = anny.Anny(topology=topo, **kwargs) if topo != "default" else anny.Anny(**kwargs)
    model = model.to(torch.float32)
    if progress and first:
        progress(f"Anny cache built in {time.time() - t0:.0f} s")
    return model


def keypoint_asset_name(topology: str) -> str:
    return f"anny_{topology}_keypoints.npz"


def volume_pairs_asset_name(topology: str) -> str:
    return f"anny_{topology}_volume_pairs.npy"


def load_keypoint_regressor(topology: str, num_vertices: int) -> tuple[torch.Tensor, list[str]]:
    """Dense (23, V) float32 regressor and its COCO labels, from the shipped asset."""
    path = paths.asset_path(keypoint_asset_name(topology))
    if not path.exists():
        raise InputFileError(path, "missing Anny keypoint regressor asset; rebuild it with `python -m core.body.build_assets`")
    data = np.load(path)
    labels = [str(s) for s in data["labels"]]
    W = np.zeros((len(labels), num_vertices), np.float32)
    W[data["rows"], data["cols"]] = data["weights"]
    return torch.from_numpy(W), labels


_REST_KEYS = ("rest_vertices", "rest_bone_heads", "rest_bone_poses")


def _flat_rest(rest: dict) -> torch.Tensor:
    """(B, D) the rest model's ``_REST_KEYS`` arrays, flattened and joined."""
    return torch.cat([rest[k].flatten(1) for k in _REST_KEYS], 1)


@dataclass(frozen=True)
class RestTangent:
    """Anny's rest model to first order about a shape (``AnnyBody.shape_tangent``).

    betas0 (1, 6) the shape; value (1, D) the rest model there (``_flat_rest``); jacobian (D, 6)
    its derivative; shapes: each array's shape without the batch axis. ``at`` is linear in the
    shape, so an optimiser sees a smooth, consistent energy; the bone rotations it gives are
    orthonormal only at ``betas0``. Its error grows with the square of the shape step: under
    0.1 mm at 0.01 in every parameter, about 1 cm at 0.05 (measured at one shape).
    """

    betas0: torch.Tensor
    value: torch.Tensor
    jacobian: torch.Tensor
    shapes: dict

    def at(self, betas: torch.Tensor) -> dict:
        """The rest model's arrays for ``betas`` (B, 6), (B, ...) each, differentiable in ``betas``."""
        flat = self.value + (betas - self.betas0) @ self.jacobian.T
        out, start = {}, 0
        for k in _REST_KEYS:
            n = int(np.prod(self.shapes[k]))
            out[k] = flat[:, start:start + n].reshape((-1,) + self.shapes[k])
            start += n
        return out


class AnnyBody(BodyModel):
    """The default body model. See the module docstring for parameters and frames."""

    name = "anny"

    # buffers, declared for the type checker
    _bone_index: torch.Tensor
    _to_canon: torch.Tensor
    _kp_regressor: torch.Tensor
    # ((betas shape, dtype, bytes), rest model) of the last no-grad ``betas`` (``_rest_model``)
    _rest_cache: tuple[tuple, dict[str, torch.Tensor]] | None
    _tangent_cache: RestTangent | None   # the last ``shape_tangent``

    def __init__(self, topology: str = DEFAULT_TOPOLOGY, progress=None, _raw_model=None):
        super().__init__()
        self._rest_cache = self._tangent_cache = None
        self.topology = topology
        self.anny = _raw_model if _raw_model is not None else build_anny(topology, progress)
        labels = list(self.anny.bone_labels)
        self.bone_labels = labels
        self.body_joint_names = [n for n, _ in ANNY_BODY_JOINTS]
        self.joint_names = labels
        self.num_betas = len(PHENOTYPES)
        self.phenotype_names = list(PHENOTYPES)   # what each beta is (betas = phenotype - 0.5)
        self.register_buffer("_bone_index", torch.tensor([labels.index(b) for _, b in ANNY_BODY_JOINTS]), persistent=False)
        self.register_buffer("_to_canon", ANNY_TO_CANONICAL.clone(), persistent=False)
        self.register_buffer("faces", self.anny.faces.long().clone(), persistent=False)
        V = self.anny.template_vertices.shape[0]
        self.num_vertices = V
        W, coco = load_keypoint_regressor(topology, V)
        self.register_buffer("_kp_regressor", W, persistent=False)
        self._coco_index = {name: i for i, name in enumerate(coco)}
        pairs_path = paths.asset_path(volume_pairs_asset_name(topology))
        pairs = np.load(pairs_path) if pairs_path.exists() else np.zeros((0, 2), np.int64)
        self.register_buffer("volume_pairs", torch.as_tensor(pairs, dtype=torch.long), persistent=False)
        self._rest_cache = None
        self.parts = self._make_parts()
        self._rest_cache = None

    def train(self, mode: bool = True):
        self._rest_cache = self._tangent_cache = None  # Anny's rest model differs between train and eval mode
        return super().train(mode)

    def _apply(self, fn, *args, **kwargs):
        self._rest_cache = self._tangent_cache = None  # .to(), .float(), ... change the numbers
        return super()._apply(fn, *args, **kwargs)

    # -- interface ---------------------------------------------------------------------------
    def _run(self, global_orient=None, transl=None, body_pose=None, betas=None, tangent=None):
        """Anny's raw forward pass plus what maps its frame to the world: (raw output dict,
        G (B, 4, 4) float32 canonical -> world rigid transform (rotation about the root));
        ``tangent``: see ``forward``."""
        given = {k: v for k, v in dict(global_orient=global_orient, transl=transl, body_pose=body_pose, betas=betas).items() if v is not None}
        B = self.check_params(given)
        zeros = self.zero_params(B)
        go = given.get("global_orient", zeros["global_orient"])
        tr = given.get("transl", zeros["transl"])
        bp = given.get("body_pose", zeros["body_pose"])
        be = given.get("betas", zeros["betas"])

        C = self._to_canon
        R_joint_canon = axis_angle_to_matrix(bp.reshape(B, -1, 3))  # (B, J, 3, 3)
        R_joint_anny = C.T @ R_joint_canon @ C
        delta = torch.eye(4, dtype=bp.dtype, device=bp.device).repeat(B, len(self.bone_labels), 1, 1)
        delta = delta.index_put((torch.arange(B)[:, None], self._bone_index[None, :]),
                                torch.nn.functional.pad(R_joint_anny, (0, 1, 0, 1)) + _hom_corner(bp))
        out = self._rest_model(be, tangent)
        transforms, bone_poses = self.anny.get_bone_transforms(delta, out["rest_bone_poses"])
        verts = self.anny.get_skinned_vertices(out["rest_vertices"].expand(B, -1, -1), transforms)
        out = dict(out, vertices=verts, bone_poses=bone_poses)
        root = out["rest_bone_heads"][:, 0] @ C.T  # (B, 3) canonical
        R = axis_angle_to_matrix(go)  # (B, 3, 3)
        G = torch.zeros(B, 4, 4, dtype=R.dtype, device=R.device)
        G[:, :3, :3] = R
        G[:, :3, 3] = root - (R @ root.unsqueeze(-1)).squeeze(-1) + tr
        G[:, 3, 3] = 1.0
        return out, G

    def shape_tangent(self, betas: torch.Tensor, step: float = 1e-3, reuse_within: float = 2e-3) -> RestTangent:
        """Anny's rest model to first order about ``betas`` (1, 6): its value there and its
        Jacobian by central differences of ``step`` (12 rest models without a gradient, as one
        batch: about 7 ms). ``forward(..., tangent=...)`` then takes the rest model from it: a
        fit whose shape is free pays the rest model's gradient (half of a forward and backward
        pass) once per outer step instead of at every evaluation (see ``RestTangent``). The last
        tangent is returned again while no shape parameter is more than ``reuse_within`` from
        its shape (the rest vertices are then within 0.05 mm of exact)."""
        last = self._tangent_cache
        if (last is not None and last.betas0.shape == betas.shape
                and float((betas.detach() - last.betas0).abs().max()) <= reuse_within):
            return last
        with torch.no_grad():
            b0 = betas.detach().clone()
            e = torch.eye(b0.shape[1], dtype=b0.dtype, device=b0.device) * step
            ends = _flat_rest(self._rest_model(torch.cat([b0 + e, b0 - e])))   # one batch of 12
            n = b0.shape[1]
            jacobian = ((ends[:n] - ends[n:]) / (2 * step)).T
            r0 = self._rest_model(b0)   # last, so the no-grad cache holds the shape itself
        shapes = {k: tuple(r0[k].shape[1:]) for k in _REST_KEYS}
        self._tangent_cache = RestTangent(b0, _flat_rest(r0), jacobian.contiguous(), shapes)
        return self._tangent_cache

    def _rest_model(self, betas: torch.Tensor, tangent: RestTangent | None = None) -> dict:
        """Anny's rest model (rest vertices, bone heads and poses, Anny frame) for ``betas`` (B, 6),
        or with ``tangent`` its first-order model (``shape_tangent``).

        It depends on the shape only and is a third of a forward pass, so it is kept for the last
        ``betas`` seen without a gradient (stages that freeze the shape, and every no-grad pass).
        """
        if tangent is not None:
            return tangent.at(betas)
        cacheable = not (betas.requires_grad and torch.is_grad_enabled())
        key = (tuple(betas.shape), betas.dtype, betas.detach().cpu().numpy().tobytes()) if cacheable else None
        if key is not None and self._rest_cache is not None and self._rest_cache[0] == key:
            return self._rest_cache[1]
        a = self.anny
        pheno = betas + 0.5
        zeros = lambda labels: pheno.new_zeros(1, len(labels))  # noqa: E731
        coeffs = a._get_phenotype_blendshape_coefficients(pheno, zeros(a.local_change_labels),
                                                          zeros(a.facial_action_labels))
        rest = a.get_rest_model(coeffs)
        if key is not None:
            self._rest_cache = (key, {k: v.detach() for k, v in rest.items()})
        return rest

    def forward(self, global_orient=None, transl=None, body_pose=None, betas=None,
                tangent: RestTangent | None = None) -> BodyOutput:
        """See ``BodyModel``. Returns vertices (B, V, 3), joints = Anny's 104 bone heads, BODY_25.
        ``tangent`` (``shape_tangent``): the rest model to first order about its shape, not exact."""
        out, G = self._run(global_orient, transl, body_pose, betas, tangent)
        C = self._to_canon
        R, t = G[:, :3, :3] @ C, G[:, None, :3, 3]  # Anny frame -> world

        def to_world(x):
            return x @ R.transpose(1, 2) + t

        verts_w = to_world(out["vertices"])
        joints_w = to_world(out["bone_poses"][..., :3, 3])
        return BodyOutput(vertices=verts_w, joints=joints_w, body25=self._body25(verts_w))

    def skeleton(self, **params) -> dict:
        """The rig behind the skinning, for armatures (see ``core/body/rig.py``):

        bone_names (J,), parents (J,), rest (B, J, 4, 4) bone matrices at rest (canonical
        frame, the body at the origin), posed (B, J, 4, 4) bone matrices (world frame), rest
        vertices (B, V, 3) canonical, and the skinning as (V, K) indices and weights: vertices
        follow ``sum_k w posed[idx] rest[idx]^-1`` exactly (Anny skins linearly).
        """
        with torch.no_grad():
            out, G = self._run(**params)
        C4 = torch.eye(4, dtype=G.dtype)
        C4[:3, :3] = self._to_canon
        return {
            "bone_names": list(self.bone_labels), "parents": [int(p) for p in self.anny.bone_parents],
            "rest": C4 @ out["rest_bone_poses"], "posed": G[:, None] @ C4 @ out["bone_poses"],
            "rest_vertices": out["rest_vertices"] @ self._to_canon.T,
            "weight_index": self.anny.vertex_bone_indices.long(), "weights": self.anny.vertex_bone_weights.float(),
        }

    def _body25(self, verts: torch.Tensor) -> torch.Tensor:
        coco = torch.einsum("kv,bvc->bkc", self._kp_regressor, verts)
        get = lambda n: coco[:, self._coco_index[n]]  # noqa: E731
        cols = []
        for name in BODY25_NAMES:
            if name == "neck":
                cols.append(0.5 * (get("left_shoulder") + get("right_shoulder")))
            elif name == "mid_hip":
                cols.append(0.5 * (get("left_hip") + get("right_hip")))
            else:
                cols.append(get(_COCO_TO_BODY25[name]))
        return torch.stack(cols, dim=1)

    def joint_limits(self) -> torch.Tensor:
        from .joint_limits import limits_for

        return limits_for(self.body_joint_names)

    def bend_joints(self):
        from .joint_limits import bend_joints_for

        return bend_joints_for(self.body_joint_names)

    # -- vertex sets -------------------------------------------------------------------------
    def _make_parts(self) -> dict[str, torch.Tensor]:
        """Vertex sets from each vertex's dominant bone (and, for gluteus/back, its side)."""
        idx = self.anny.vertex_bone_indices
        w = self.anny.vertex_bone_weights
        dominant = idx.gather(1, w.argmax(1, keepdim=True))[:, 0].tolist()
        bone_of = [self.bone_labels[b] for b in dominant]
        with torch.no_grad():
            out = self.forward()
        rest, joints = out.vertices[0], out.joints[0]
        parts = {}
        for part, prefixes in _PART_BONES.items():
            parts[part] = torch.tensor([i for i, b in enumerate(bone_of) if b.startswith(prefixes)], dtype=torch.long)
        root = joints[0]
        behind = rest[:, 2] < root[2] - 0.02  # canonical z forward: behind the pelvis
        pelvis_bones = ("root", "pelvis", "upperleg01")
        y = rest[:, 1]
        glute = [i for i, b in enumerate(bone_of) if b.startswith(pelvis_bones) and behind[i] and root[1] - 0.2 < y[i] < root[1] + 0.1]
        back = [i for i, b in enumerate(bone_of) if b.startswith(("spine", "clavicle", "shoulder01")) and behind[i]]
        parts["gluteus"] = torch.tensor(glute, dtype=torch.long)
        parts["back"] = torch.tensor(back, dtype=torch.long)
        return parts


def _hom_corner(ref: torch.Tensor) -> torch.Tensor:
    """(4, 4) matrix with a single 1 at [3, 3]: completes a padded 3x3 into a homogeneous 4x4."""
    m = torch.zeros(4, 4, dtype=ref.dtype, device=ref.device)
    m[3, 3] = 1.0
    return m
