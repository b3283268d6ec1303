"""SMPL-X behind the ``BodyModel`` interface, loaded from the user's own licensed ``.npz`` file.

SMPL-X (Pavlakos et al. 2019) is not shipped with FZ Fit: the user downloads
``SMPLX_{NEUTRAL,MALE,FEMALE}.npz`` from the SMPL-X website under its licence and points
``SMPLXBody`` at the file or at the folder holding them.

The model is linear blend skinning with shape/expression blend shapes and pose correctives,
written here as a few small functions (``axis_angle_to_matrix``, ``blend_shapes``,
``pose_correctives``, ``regress_joints``, ``rigid_transforms``, ``skin_vertices``). Everything
is batched, differentiable and float32; results match the ``smplx`` package (``smplx.SMPLX``)
to float32 rounding.

Frames: SMPL-X's own canonical frame is the engine's (y up, +z forward, +x the body's left,
metres), so no rotation is applied. ``global_orient`` rotates the body about the pelvis joint,
then ``transl`` is added (``v_world = R (v - j_pelvis) + j_pelvis + transl``), as in ``smplx``.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from ..errors import InputFileError, ParameterError
from .base import PART_NAMES, BodyModel, BodyOutput
from .rotations import axis_angle_to_matrix
from .smplx_joints import (
    BODY25_FROM_JOINTS,
    BODY_JOINT_NAMES,
    JOINT_NAMES,
    KEYPOINT_VERTICES,
    NUM_FACE_LANDMARKS,
    NUM_FACES,
    NUM_JOINTS,
    NUM_VERTICES,
)
from .volume_points import cached_volume_pairs

GENDERS = ("neutral", "male", "female")
NUM_HAND_JOINTS = 15
NUM_POSE_FEATURES = (NUM_JOINTS - 1) * 9  # 486: (R - I) of every non-root joint

# Array name -> expected shape in the .npz (None: any size). Checked on load.
REQUIRED_ARRAYS = {
    "v_template": (NUM_VERTICES, 3),
    "f": (NUM_FACES, 3),
    "shapedirs": (NUM_VERTICES, 3, None),
    "posedirs": (NUM_VERTICES, 3, NUM_POSE_FEATURES),
    "J_regressor": (NUM_JOINTS, NUM_VERTICES),
    "weights": (NUM_VERTICES, NUM_JOINTS),
    "kintree_table": (2, NUM_JOINTS),
    "hands_componentsl": (3 * NUM_HAND_JOINTS, 3 * NUM_HAND_JOINTS),
    "hands_componentsr": (3 * NUM_HAND_JOINTS, 3 * NUM_HAND_JOINTS),
    "hands_meanl": (3 * NUM_HAND_JOINTS,),
    "hands_meanr": (3 * NUM_HAND_JOINTS,),
}
# Used when present (static face landmarks, appended to ``BodyOutput.extras``).
OPTIONAL_ARRAYS = {
    "lmk_faces_idx": (NUM_FACE_LANDMARKS,),
    "lmk_bary_coords": (NUM_FACE_LANDMARKS, 3),
}

# PROX ``body_segments`` files per part (``verts_ind`` lists; ``body_mask.json`` is a plain list
# of head vertices). Parts without a file here (``feet``) are always derived from skinning.
PROX_SEGMENT_FILES = {
    "legs": ("L_Leg.json", "R_Leg.json"),
    "hands": ("L_Hand.json", "R_Hand.json"),
    "gluteus": ("gluteus.json",),
    "back": ("back.json",),
    "thighs": ("thighs.json",),
    "head": ("body_mask.json",),
}

# Skeleton joints whose vertices (by dominant skinning weight) make up each derived part.
# gluteus, back and thighs are further split geometrically, see ``derive_parts``.
PART_JOINTS = {
    "head": (15, 22, 23, 24),                                    # head, jaw, eyes
    "hands": (20, 21) + tuple(range(25, 55)),                    # wrists (palms) + fingers
    "feet": (7, 8, 10, 11),                                      # ankles + toes
    "legs": (4, 5, 7, 8, 10, 11),                                # lower legs incl. feet
    "thighs": (1, 2),                                            # hips drive the thighs
    "gluteus": (0, 1, 2),                                        # pelvis + hips, seat side
    "back": (0, 3, 6, 9, 13, 14),                                # pelvis, spine, collars, rear
}

# Anatomical limits (radians) of the axis-angle components of the body joints, in the joint's
# local axes (x the body's left, y up, z forward at rest), for the left side and the midline.
# Right-side joints are the mirror images (x kept, y and z negated). Signs worked out from the
# T-pose (left arm along +x, palm down; legs along -y; feet along +z):
#   hip/knee +x moves the foot backwards (knee flexion, hip extension);
#   left shoulder +z raises the arm, -y swings it forward; left elbow -y flexes (hand forward);
#   spine/neck +x bends forward; ankle/toe +x points the toes down; left wrist -z flexes (palm).
_LIMITS_LEFT = {
    "left_hip": ((-2.3, 0.5), (-0.7, 0.8), (-0.5, 0.9)),
    "left_knee": ((0.0, 2.6), (-0.2, 0.2), (-0.1, 0.1)),
    "left_ankle": ((-0.4, 0.9), (-0.4, 0.4), (-0.6, 0.35)),
    "left_foot": ((-0.9, 0.6), (-0.2, 0.2), (-0.2, 0.2)),
    "left_collar": ((-0.3, 0.3), (-0.4, 0.3), (-0.2, 0.5)),
    "left_shoulder": ((-1.4, 1.4), (-2.2, 0.8), (-1.8, 1.6)),
    "left_elbow": ((-0.9, 0.9), (-2.6, 0.0), (-0.15, 0.15)),
    "left_wrist": ((-1.0, 1.0), (-0.4, 0.6), (-1.4, 1.2)),
    "spine1": ((-0.35, 0.6), (-0.35, 0.35), (-0.3, 0.3)),
    "spine2": ((-0.35, 0.6), (-0.35, 0.35), (-0.3, 0.3)),
    "spine3": ((-0.35, 0.6), (-0.35, 0.35), (-0.3, 0.3)),
    "neck": ((-0.6, 0.8), (-0.7, 0.7), (-0.5, 0.5)),
    "head": ((-0.5, 0.6), (-0.6, 0.6), (-0.4, 0.4)),
}


# -- loading --------------------------------------------------------------------------------
def resolve_model_file(model_path, gender: str) -> Path:
    """The ``.npz`` to load: ``model_path`` itself, or ``SMPLX_<GENDER>.npz`` inside it (or
    inside its ``smplx/`` sub-folder). Raises ``InputFileError`` if nothing is there."""
    path = Path(model_path).expanduser()
    if not path.is_dir():
        if not path.exists():
            raise InputFileError(path, "SMPL-X model file not found")
        return path
    name = f"SMPLX_{gender.upper()}.npz"
    candidates = [path / name, path / "smplx" / name]
    for cand in candidates:
        if cand.is_file():
            return cand
    raise InputFileError(candidates[0], f"SMPL-X model file not found (also looked for {candidates[1]})")


def _check_array(path: Path, name: str, arr: np.ndarray, expected: tuple) -> None:
    """Raise ``InputFileError`` naming ``path`` and ``name`` if ``arr`` is not a finite numeric
    array of shape ``expected`` (``None`` entries match any size)."""
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise InputFileError(path, f"array '{name}' has non-numeric dtype {arr.dtype}")
    ok = arr.ndim == len(expected) and all(e is None or e == s for e, s in zip(expected, arr.shape))
    if not ok:
        want = "(" + ", ".join("N" if e is None else str(e) for e in expected) + ")"
        raise InputFileError(path, f"array '{name}' has shape {arr.shape}, expected {want}")
    if np.issubdtype(arr.dtype, np.floating) and not np.isfinite(arr).all():
        raise InputFileError(path, f"array '{name}' contains NaN or infinite values")


def load_model_arrays(path: Path) -> dict[str, np.ndarray]:
    """Read and validate the SMPL-X arrays of an ``.npz`` file.

    Returns name -> array for every ``REQUIRED_ARRAYS`` entry and the ``OPTIONAL_ARRAYS``
    present. Raises ``InputFileError`` (naming the file and the array) when the file is not an
    npz archive, an array is missing, has the wrong shape or holds non-finite values.
    """
    if path.suffix.lower() == ".pkl":
        raise InputFileError(path, "only the .npz release of SMPL-X is supported (SMPLX_*.npz)")
    try:
        archive = np.load(path, allow_pickle=False)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the user's to fix
        raise InputFileError(path, f"not a readable .npz archive ({exc})") from exc
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise InputFileError(path, "not an .npz archive (a single .npy array?)")
    arrays = {}
    with archive:
        for name, shape in {**REQUIRED_ARRAYS, **OPTIONAL_ARRAYS}.items():
            if name not in archive.files:
                if name in REQUIRED_ARRAYS:
                    raise InputFileError(path, f"array '{name}' is missing (not an SMPL-X model file?)")
                continue
            try:
                arr = archive[name]
            except Exception as exc:  # noqa: BLE001 - corrupt member or pickled object
                raise InputFileError(path, f"array '{name}' cannot be read ({exc})") from exc
            _check_array(path, name, arr, shape)
            arrays[name] = arr
    _check_topology(path, arrays)
    return arrays


def _check_topology(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Index ranges and the kinematic tree (every parent precedes its child)."""
    faces = arrays["f"]
    if faces.min() < 0 or faces.max() >= NUM_VERTICES:
        raise InputFileError(path, f"array 'f' has vertex indices outside [0, {NUM_VERTICES})")
    parents = kintree_parents(arrays["kintree_table"])
    bad = [j for j in range(1, NUM_JOINTS) if not 0 <= parents[j] < j]
    if bad:
        raise InputFileError(path, f"array 'kintree_table' has invalid parents for joints {bad}")
    if "lmk_faces_idx" in arrays:
        idx = arrays["lmk_faces_idx"]
        if idx.min() < 0 or idx.max() >= NUM_FACES:
            raise InputFileError(path, "array 'lmk_faces_idx' has face indices out of range")


def kintree_parents(kintree_table: np.ndarray) -> list[int]:
    """(2, 55) ``kintree_table`` -> list of 55 parent indices, -1 for the root."""
    parents = [int(p) for p in np.asarray(kintree_table[0], dtype=np.int64)]
    parents[0] = -1
    return parents


def split_shape_space(num_dirs: int, path: Path) -> tuple[int, int]:
    """Sizes of the shape and expression spaces stored in ``shapedirs``: SMPL-X 1.1 stores
    300 + 100 components, SMPL-X 1.0 only 10 + 10 (the ``smplx`` package's rule)."""
    if num_dirs >= 400:
        return 300, 100
    if num_dirs >= 20:
        return 10, 10
    raise InputFileError(path, f"array 'shapedirs' has {num_dirs} components, expected 400 (or 20)")


# -- linear blend skinning ------------------------------------------------------------------
def blend_shapes(coeffs: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """Linear blend shapes. coeffs (B, K), dirs (K, V * 3) -> offsets (B, V, 3), metres,
    canonical frame."""
    return (coeffs @ dirs).reshape(coeffs.shape[0], -1, 3)


def pose_correctives(rot: torch.Tensor, posedirs: torch.Tensor) -> torch.Tensor:
    """Pose-dependent corrective offsets. rot (B, J, 3, 3) local joint rotations, posedirs
    ((J - 1) * 9, V * 3) -> (B, V, 3), metres, canonical frame. The feature is ``R - I`` of
    every non-root joint, flattened row-major."""
    eye = torch.eye(3, dtype=rot.dtype, device=rot.device)
    feature = (rot[:, 1:] - eye).reshape(rot.shape[0], -1)
    return (feature @ posedirs).reshape(rot.shape[0], -1, 3)


def regress_joints(regressor: torch.Tensor, vertices: torch.Tensor) -> torch.Tensor:
    """Joint positions as fixed linear combinations of vertices. regressor (J, V),
    vertices (B, V, 3) -> (B, J, 3), same frame as the vertices."""
    return torch.matmul(regressor, vertices)


def rigid_transforms(rot: torch.Tensor, joints: torch.Tensor, parents: list[int]):
    """Forward kinematics.

    rot (B, J, 3, 3) parent-relative rotations; joints (B, J, 3) rest joint positions
    (canonical frame); parents: J parent indices, -1 for the root, parents before children.

    Returns ``(world_rot (B, J, 3, 3), posed_joints (B, J, 3), offsets (B, J, 3))``: a rest
    point ``x`` moving rigidly with joint ``j`` goes to ``world_rot[j] @ x + offsets[j]``
    (root rotation about the root joint, no global translation).
    """
    rots = [rot[:, 0]]
    heads = [joints[:, 0]]
    for j in range(1, len(parents)):
        p = parents[j]
        bone = (joints[:, j] - joints[:, p]).unsqueeze(-1)                 # (B, 3, 1)
        rots.append(rots[p] @ rot[:, j])
        heads.append(heads[p] + (rots[p] @ bone).squeeze(-1))
    world_rot = torch.stack(rots, 1)
    posed = torch.stack(heads, 1)
    offsets = posed - (world_rot @ joints.unsqueeze(-1)).squeeze(-1)
    return world_rot, posed, offsets


def skin_vertices(vertices: torch.Tensor, weights: torch.Tensor, world_rot: torch.Tensor,
                  offsets: torch.Tensor) -> torch.Tensor:
    """Linear blend skinning. vertices (B, V, 3) rest-pose (shaped + correctives), weights
    (V, J), world_rot (B, J, 3, 3), offsets (B, J, 3) from ``rigid_transforms`` ->
    (B, V, 3) posed vertices, same frame as the transforms."""
    b, j = world_rot.shape[:2]
    per_joint = torch.cat([world_rot.reshape(b, j, 9), offsets], -1)      # (B, J, 12)
    blended = torch.matmul(weights, per_joint)                            # (B, V, 12)
    rot = blended[..., :9].reshape(b, -1, 3, 3)
    # per-vertex 3x3 products written elementwise: far faster than a bmm of 10k tiny matrices
    return (rot * vertices.unsqueeze(-2)).sum(-1) + blended[..., 9:]


def barycentric_points(vertices: torch.Tensor, faces: torch.Tensor, face_idx: torch.Tensor,
                       bary: torch.Tensor) -> torch.Tensor:
    """Points on the mesh. vertices (B, V, 3), faces (F, 3), face_idx (L,), bary (L, 3)
    -> (B, L, 3), same frame as the vertices."""
    corners = vertices[:, faces[face_idx]]                                # (B, L, 3, 3)
    return (corners * bary[None, :, :, None]).sum(2)


# -- body parts -----------------------------------------------------------------------------
def derive_parts(v_template: np.ndarray, rest_joints: np.ndarray, weights: np.ndarray) -> dict:
    """Vertex sets for every ``PART_NAMES`` entry from the dominant skinning joint.

    v_template (V, 3) and rest_joints (55, 3): rest pose, canonical frame (y up, +z forward);
    weights (V, 55). A vertex belongs to the part of its ``argmax`` joint (``PART_JOINTS``);
    then, on the rest template:

    * gluteus: pelvis/hip vertices behind the hip joints (z below their mean z), below the
      pelvis joint and above 35 % of the way from the hip joints down to the knees;
    * back: pelvis/spine/collar vertices behind the spine joints and above the pelvis joint;
    * thighs: hip-joint vertices that are not gluteus.

    A geometric filter that would leave a part empty falls back to the unfiltered joint group.
    Returns name -> (K,) int64 sorted vertex indices.
    """
    dominant = weights.argmax(1)
    group = {name: np.isin(dominant, joints) for name, joints in PART_JOINTS.items()}
    x = v_template
    hip_y, hip_z = rest_joints[[1, 2], 1].mean(), rest_joints[[1, 2], 2].mean()
    knee_y = rest_joints[[4, 5], 1].mean()
    pelvis_y = rest_joints[0, 1]
    spine_z = rest_joints[[3, 6, 9], 2].mean()
    seat = (x[:, 2] < hip_z) & (x[:, 1] < pelvis_y) & (x[:, 1] > hip_y - 0.35 * (hip_y - knee_y))
    masks = dict(group)
    masks["gluteus"] = _nonempty(group["gluteus"] & seat, group["gluteus"])
    masks["back"] = _nonempty(group["back"] & (x[:, 2] < spine_z) & (x[:, 1] > pelvis_y), group["back"])
    masks["thighs"] = _nonempty(group["thighs"] & ~masks["gluteus"], group["thighs"])
    return {name: np.flatnonzero(masks[name]).astype(np.int64) for name in PART_NAMES}


def _nonempty(mask: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    return mask if mask.any() else fallback


def load_body_segments(folder, num_vertices: int) -> dict[str, np.ndarray]:
    """PROX ``body_segments`` vertex sets found in ``folder`` (see ``PROX_SEGMENT_FILES``).

    Returns part name -> (K,) int64 sorted unique indices for the parts whose files are all
    present (left/right files are united). Raises ``InputFileError`` if the folder is missing
    or a file is not valid JSON / holds indices outside ``[0, num_vertices)``.
    """
    folder = Path(folder).expanduser()
    if not folder.is_dir():
        raise InputFileError(folder, "body_segments folder not found")
    parts = {}
    for part, files in PROX_SEGMENT_FILES.items():
        paths = [folder / f for f in files]
        if all(p.is_file() for p in paths):
            parts[part] = np.unique(np.concatenate([_read_segment(p, num_vertices) for p in paths]))
    return parts


def _read_segment(path: Path, num_vertices: int) -> np.ndarray:
    """One segment file: ``{"verts_ind": [...]}`` or a plain list -> (K,) int64."""
    try:
        data = json.loads(path.read_text())
        idx = np.asarray(data["verts_ind"] if isinstance(data, dict) else data, dtype=np.int64).reshape(-1)
    except Exception as exc:  # noqa: BLE001 - malformed user file
        raise InputFileError(path, f"not a body segment file (expected a 'verts_ind' list): {exc}") from exc
    if idx.size and (idx.min() < 0 or idx.max() >= num_vertices):
        raise InputFileError(path, f"vertex indices outside [0, {num_vertices})")
    return idx


# -- the model --------------------------------------------------------------------------------
class SMPLXBody(BodyModel):
    """SMPL-X body model (10475 vertices, 55 joints), float32, batched, differentiable.

    Args:
        model_path: ``SMPLX_*.npz`` file, or a folder holding ``SMPLX_<GENDER>.npz``.
        gender: ``neutral``, ``male`` or ``female``; picks the file inside a folder.
        num_betas: shape coefficients used (<= 300; <= 10 for SMPL-X 1.0 files).
        num_expression: expression coefficients used (<= 100; <= 10 for 1.0 files).
        use_pca: hand poses are ``num_pca_comps`` PCA coefficients instead of 45 axis-angles.
        num_pca_comps: PCA components per hand (1..45) when ``use_pca``.
        flat_hand_mean: if False (default, as in ``smplx`` and SMPLify-X) the file's mean hand
            pose is added to the hand parameters, so zero hand parameters give relaxed hands.
        body_segments_dir: optional PROX ``body_segments`` folder; its vertex sets replace the
            skinning-derived ``parts`` they cover (``part_sources`` says which came from where).
        progress: optional ``progress(msg)``, told when the volume pairs are computed (first
            use of a model file; then they come from the user's cache).

    Parameters of ``forward`` (all optional, zeros by default; ``param_shapes`` lists them):
    ``global_orient`` (B, 3), ``transl`` (B, 3), ``body_pose`` (B, 63), ``betas``
    (B, num_betas), ``left_hand_pose`` / ``right_hand_pose`` (B, 45 or num_pca_comps),
    ``jaw_pose``, ``leye_pose``, ``reye_pose`` (B, 3), ``expression`` (B, num_expression).
    """

    name = "smplx"
    shape_bound = 3.0  # betas are in standard deviations of the shape space
    scan_surface = "vertices"  # 10,475 vertices, one to two centimetres apart on the body

    # buffers (``_register_arrays``), declared for the type checker
    v_template: torch.Tensor
    shapedirs: torch.Tensor
    posedirs: torch.Tensor
    J_regressor: torch.Tensor
    lbs_weights: torch.Tensor
    keypoint_vertices: torch.Tensor
    body25_index: torch.Tensor
    lmk_faces_idx: torch.Tensor
    lmk_bary_coords: torch.Tensor

    def __init__(self, model_path, gender: str = "neutral", num_betas: int = 10,
                 num_expression: int = 10, use_pca: bool = False, num_pca_comps: int = 12,
                 flat_hand_mean: bool = False, body_segments_dir=None, progress=None):
        super().__init__()
        self.gender = _check_gender(gender)
        self.model_file = resolve_model_file(model_path, self.gender)
        arrays = load_model_arrays(self.model_file)
        n_shape, n_expr = split_shape_space(arrays["shapedirs"].shape[2], self.model_file)
        self.num_betas = _check_count("num_betas", num_betas, 1, n_shape)
        self.num_expression = _check_count("num_expression", num_expression, 0, n_expr)
        self.use_pca = bool(use_pca)
        self.num_pca_comps = _check_count("num_pca_comps", num_pca_comps, 1, 45) if use_pca else 0
        self.hand_dim = self.num_pca_comps if self.use_pca else 3 * NUM_HAND_JOINTS
        self.flat_hand_mean = bool(flat_hand_mean)
        self.body_joint_names = list(BODY_JOINT_NAMES)
        self.joint_names = list(JOINT_NAMES)
        self.parents = kintree_parents(arrays["kintree_table"])
        self._register_arrays(arrays, n_shape)
        self.parts, self.part_sources = self._build_parts(arrays, body_segments_dir)
        self.num_vertices = NUM_VERTICES
        pairs = cached_volume_pairs(arrays["v_template"], arrays["f"], f"smplx_{self.gender}",
                                    progress=progress)
        self.register_buffer("volume_pairs", torch.as_tensor(pairs, dtype=torch.long), persistent=False)

    # -- construction helpers ------------------------------------------------------------------
    def _register_arrays(self, arrays: dict, n_shape: int) -> None:
        """Model arrays as float32 / int64 buffers in the layouts the forward pass uses."""
        def f32(a):
            return torch.as_tensor(np.ascontiguousarray(a, dtype=np.float32))

        dirs = np.concatenate([arrays["shapedirs"][:, :, :self.num_betas],
                               arrays["shapedirs"][:, :, n_shape:n_shape + self.num_expression]], 2)
        self.register_buffer("v_template", f32(arrays["v_template"]))                 # (V, 3)
        self.register_buffer("faces", torch.as_tensor(arrays["f"].astype(np.int64)))  # (F, 3)
        self.register_buffer("shapedirs", f32(dirs.reshape(NUM_VERTICES * 3, -1).T))  # (K, V*3)
        self.register_buffer("posedirs", f32(arrays["posedirs"].reshape(NUM_VERTICES * 3, -1).T))
        self.register_buffer("J_regressor", f32(arrays["J_regressor"]))               # (55, V)
        self.register_buffer("lbs_weights", f32(arrays["weights"]))                   # (V, 55)
        self.register_buffer("keypoint_vertices", torch.tensor(list(KEYPOINT_VERTICES.values())))
        self.register_buffer("body25_index", torch.tensor(BODY25_FROM_JOINTS))
        for side in "lr":
            comps = arrays[f"hands_components{side}"][:self.num_pca_comps]
            mean = np.zeros(45) if self.flat_hand_mean else arrays[f"hands_mean{side}"]
            self.register_buffer(f"hand_components_{side}", f32(comps))               # (P, 45)
            self.register_buffer(f"hand_mean_{side}", f32(mean))                      # (45,)
        self.has_landmarks = "lmk_faces_idx" in arrays and "lmk_bary_coords" in arrays
        if self.has_landmarks:
            self.register_buffer("lmk_faces_idx", torch.as_tensor(arrays["lmk_faces_idx"].astype(np.int64)))
            self.register_buffer("lmk_bary_coords", f32(arrays["lmk_bary_coords"]))

    def _build_parts(self, arrays: dict, body_segments_dir):
        """(parts, part_sources): PROX segments where given, skinning-derived otherwise."""
        rest_joints = arrays["J_regressor"] @ arrays["v_template"]
        derived = derive_parts(arrays["v_template"], rest_joints, arrays["weights"])
        prox = load_body_segments(body_segments_dir, NUM_VERTICES) if body_segments_dir else {}
        parts = {n: torch.as_tensor(prox.get(n, derived[n])) for n in PART_NAMES}
        sources = {n: ("body_segments" if n in prox else "skinning") for n in PART_NAMES}
        return parts, sources

    # -- parameters ------------------------------------------------------------------------------
    def param_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-sample shape of every ``forward`` parameter: the base ones plus hands, jaw,
        eyes and expression."""
        shapes = super().param_shapes()
        shapes.update({
            "left_hand_pose": (self.hand_dim,),
            "right_hand_pose": (self.hand_dim,),
            "jaw_pose": (3,),
            "leye_pose": (3,),
            "reye_pose": (3,),
            "expression": (self.num_expression,),
        })
        return shapes

    def _complete_params(self, params: dict) -> dict[str, torch.Tensor]:
        """Validate, fill missing (or None) parameters with zeros, cast to the model's float32."""
        params = {k: v for k, v in params.items() if v is not None}
        batch = self.check_params(params)
        dtype, dev = self.v_template.dtype, self.v_template.device
        full = {}
        for key, shape in self.param_shapes().items():
            value = params.get(key)
            full[key] = (torch.zeros((batch,) + shape, dtype=dtype, device=dev) if value is None
                         else value.to(device=dev, dtype=dtype))
        return full

    def hand_axis_angle(self, pose: torch.Tensor, side: str) -> torch.Tensor:
        """Hand parameters (B, hand_dim) of ``side`` ('l' or 'r') -> (B, 45) axis-angles of the
        15 finger joints (PCA expanded, mean hand pose added unless ``flat_hand_mean``)."""
        if self.use_pca:
            pose = pose @ getattr(self, f"hand_components_{side}")
        return pose + getattr(self, f"hand_mean_{side}")

    def full_pose(self, p: dict[str, torch.Tensor]) -> torch.Tensor:
        """Completed parameters -> (B, 55, 3) axis-angle of every skeleton joint, SMPL-X order."""
        parts = [p["global_orient"], p["body_pose"], p["jaw_pose"], p["leye_pose"], p["reye_pose"],
                 self.hand_axis_angle(p["left_hand_pose"], "l"),
                 self.hand_axis_angle(p["right_hand_pose"], "r")]
        return torch.cat(parts, 1).reshape(-1, NUM_JOINTS, 3)

    # -- evaluation ------------------------------------------------------------------------------
    def forward(self, **params) -> BodyOutput:
        """Posed SMPL-X bodies.

        Returns ``BodyOutput`` with vertices (B, 10475, 3), joints (B, 76, 3) (``joint_names``:
        55 skeleton joints + 21 vertex keypoints), body25 (B, 25, 3), all float32 metres in the
        world frame; extras: ``full_pose`` (B, 55, 3) axis-angle and, when the file has them,
        ``landmarks`` (B, 51, 3) static face landmarks (world frame).
        """
        p = self._complete_params(params)
        pose = self.full_pose(p)                                                  # (B, 55, 3)
        rot = axis_angle_to_matrix(pose)                                          # (B, 55, 3, 3)
        coeffs = torch.cat([p["betas"], p["expression"]], 1)
        v_shaped = self.v_template + blend_shapes(coeffs, self.shapedirs)         # (B, V, 3)
        rest_joints = regress_joints(self.J_regressor, v_shaped)                  # (B, 55, 3)
        v_posed = v_shaped + pose_correctives(rot, self.posedirs)
        world_rot, joints, offsets = rigid_transforms(rot, rest_joints, self.parents)
        shift = p["transl"].unsqueeze(1)
        vertices = skin_vertices(v_posed, self.lbs_weights, world_rot, offsets) + shift
        joints = torch.cat([joints + shift, vertices[:, self.keypoint_vertices]], 1)
        extras = {"full_pose": pose}
        if self.has_landmarks:
            extras["landmarks"] = barycentric_points(vertices, self.faces, self.lmk_faces_idx,
                                                     self.lmk_bary_coords)
        return BodyOutput(vertices=vertices, joints=joints, body25=joints[:, self.body25_index],
                          extras=extras)

    def skeleton(self, **params) -> dict:
        """The rig behind the skinning, for armatures (see ``core/body/rig.py``): bone_names,
        parents, rest (B, J, 4, 4) at rest (canonical frame, shaped joints), posed (B, J, 4, 4)
        world frame, rest vertices (B, V, 3) shaped, skinning as (V, 4) indices and weights.
        Pose correctives are not part of an armature: skinning the rest vertices with these
        matrices reproduces ``forward`` up to them (a few millimetres)."""
        with torch.no_grad():
            p = self._complete_params(params)
            rot = axis_angle_to_matrix(self.full_pose(p))
            v_shaped = self.v_template + blend_shapes(torch.cat([p["betas"], p["expression"]], 1), self.shapedirs)
            rest_joints = regress_joints(self.J_regressor, v_shaped)
            world_rot, joints, _ = rigid_transforms(rot, rest_joints, self.parents)
        B, J = rot.shape[:2]
        rest = torch.eye(4).repeat(B, J, 1, 1)
        rest[..., :3, 3] = rest_joints
        posed = torch.eye(4).repeat(B, J, 1, 1)
        posed[..., :3, :3] = world_rot
        posed[..., :3, 3] = joints + p["transl"].unsqueeze(1)
        w, idx = self.lbs_weights.topk(4, dim=1)
        return {"bone_names": list(self.joint_names[:J]), "parents": [int(q) for q in self.parents],
                "rest": rest, "posed": posed, "rest_vertices": v_shaped,
                "weight_index": idx, "weights": w / w.sum(1, keepdim=True)}

    # -- pose prior support --------------------------------------------------------------------
    def joint_limits(self) -> torch.Tensor:
        """(21, 3, 2) float32 radians: [lower, upper] of each axis-angle component of each body
        joint (``body_joint_names`` order, joint-local axes). Right side mirrors the left."""
        rows = [_joint_limit(name) for name in self.body_joint_names]
        return torch.tensor(rows, dtype=torch.float32)

    def bend_joints(self) -> dict[str, tuple[int, int, float]]:
        """Elbows bend about their local y axis (left: negative, right: positive), knees about
        +x; ``sign * theta[axis] > 0`` is hyper-extension (the SMPLify-X angle prior)."""
        idx = self.body_joint_names.index
        return {
            "left_elbow": (idx("left_elbow"), 1, 1.0),
            "right_elbow": (idx("right_elbow"), 1, -1.0),
            "left_knee": (idx("left_knee"), 0, -1.0),
            "right_knee": (idx("right_knee"), 0, -1.0),
        }


def _joint_limit(name: str) -> list[list[float]]:
    """[[lo, hi]] x 3 for one body joint; right joints mirror the left (y, z negated)."""
    if name.startswith("right_"):
        (xl, xh), (yl, yh), (zl, zh) = _LIMITS_LEFT["left_" + name[len("right_"):]]
        return [[xl, xh], [-yh, -yl], [-zh, -zl]]
    return [list(r) for r in _LIMITS_LEFT[name]]


def _check_gender(gender) -> str:
    g = str(gender).lower()
    if g not in GENDERS:
        raise ParameterError(f"smplx: unknown gender {gender!r}; valid: {', '.join(GENDERS)}")
    return g


def _check_count(name: str, value, lo: int, hi: int) -> int:
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or not lo <= value <= hi:
        raise ParameterError(f"smplx: {name}={value!r} must be an integer in [{lo}, {hi}] for this model file")
    return int(value)


__all__ = ["SMPLXBody", "GENDERS"]
