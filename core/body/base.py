"""The one interface every body model implements (Anny, SMPL-X).

A body model is a ``torch.nn.Module``; everything is float32 on the CPU (or the module's device),
batched and differentiable.

Canonical frame: y up, +z forward (the direction the body faces), +x the body's left, metres;
the SMPL-X convention. Anny is rotated into it by its wrapper.

Parameters (all ``(B, ...)`` float32):

* ``global_orient`` ``(B, 3)`` axis-angle, rotation of the whole body about its root joint
  (pelvis), from the canonical frame to the world frame;
* ``transl`` ``(B, 3)`` metres, world frame, added after the rotation (SMPL-X semantics:
  ``v_world = R (v - j_root) + j_root + transl``);
* ``body_pose`` ``(B, 3 * len(body_joint_names))`` axis-angle per optimisable body joint, in the
  joint's parent-relative frame, zero = rest pose;
* ``betas`` ``(B, num_betas)`` shape coefficients; zero = the model's mean/neutral shape.

Model-specific extras (SMPL-X hands, jaw, expression) are keyword arguments with zero defaults.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch

from ..errors import ParameterError

# OpenPose BODY_25 keypoint order (index -> name).
BODY25_NAMES = [
    "nose", "neck", "right_shoulder", "right_elbow", "right_wrist",
    "left_shoulder", "left_elbow", "left_wrist", "mid_hip",
    "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle",
    "right_eye", "left_eye", "right_ear", "left_ear",
    "left_big_toe", "left_small_toe", "left_heel",
    "right_big_toe", "right_small_toe", "right_heel",
]
# BODY25_MIRROR[i]: the index of keypoint i's counterpart on the other side (itself on the
# midline): ``kp[BODY25_MIRROR]`` exchanges a detection's left and right labels.
BODY25_MIRROR = [BODY25_NAMES.index(n.replace("left_", "#").replace("right_", "left_").replace("#", "right_"))
                 for n in BODY25_NAMES]

# Vertex-set names every model provides in ``BodyModel.parts``.
PART_NAMES = ("legs", "hands", "gluteus", "back", "thighs", "feet", "head")
# Model-specific parameters of SMPL-X's hands and face that a fit may optimise when asked (a
# stage's ``optimise``); zero = rest (SMPL-X's mean relaxed hand, a neutral face).
HAND_FACE_PARAMETERS = ("left_hand_pose", "right_hand_pose", "jaw_pose", "expression")
# Parts PROX-D uses for contact.
CONTACT_PARTS = ("legs", "hands", "gluteus", "back", "thighs")


@dataclass
class BodyOutput:
    """What a forward pass returns.

    vertices: (B, V, 3) float32, metres, world frame.
    joints:   (B, J, 3) float32, the model's own skeleton joints, world frame.
    body25:   (B, 25, 3) float32, OpenPose BODY_25 keypoints (``BODY25_NAMES``), world frame.
    """

    vertices: torch.Tensor
    joints: torch.Tensor
    body25: torch.Tensor
    extras: dict = field(default_factory=dict)


class BodyModel(torch.nn.Module):
    """Abstract body model. Subclasses set the attributes below in ``__init__``.

    Attributes:
        name: ``"anny"`` or ``"smplx"``.
        faces: (F, 3) int64 triangle indices.
        num_vertices: V, the rows of ``BodyOutput.vertices`` (a vertex may belong to no face).
        num_betas: number of shape coefficients.
        body_joint_names: names of the optimisable body joints, in ``body_pose`` order.
        joint_names: names of the rows of ``BodyOutput.joints``.
        parts: dict part name -> (K,) int64 vertex indices, for every name in ``PART_NAMES``.
        volume_pairs: (P, 2) int64 front / back vertex pairs the internal points interpolate
            (``volume_points.py``).
        scan_surface: what the fit's scan-to-body term matches the scan to by default:
            ``"dense"`` the vertices, edge midpoints and face centroids (a coarse mesh, so the
            distances are not floored by its vertex spacing: Anny's 1229 vertices) or
            ``"vertices"`` the vertices alone (a fine mesh: SMPL-X's 10,475, where the dense
            surface would be 62k points to index at every evaluation).
        shape_bound: |betas| beyond this is penalised steeply by the fit's shape term (Anny:
            0.5, the edge of its phenotype range; SMPL-X: 3 standard deviations).
    """

    # set by every subclass (``faces`` and ``volume_pairs`` as buffers); declared, not assigned,
    # here, so ``register_buffer`` can create them
    faces: torch.Tensor
    parts: dict[str, torch.Tensor]
    volume_pairs: torch.Tensor

    name: str = "abstract"
    num_betas: int = 0
    num_vertices: int = 0
    shape_bound: float = 0.5
    scan_surface: str = "dense"
    body_joint_names: list[str] = []
    joint_names: list[str] = []

    # -- parameters -----------------------------------------------------------------------
    @property
    def num_body_joints(self) -> int:
        return len(self.body_joint_names)

    def param_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-sample shape of every parameter ``forward`` accepts (without the batch axis)."""
        return {
            "global_orient": (3,),
            "transl": (3,),
            "body_pose": (3 * self.num_body_joints,),
            "betas": (self.num_betas,),
        }

    def zero_params(self, batch_size: int = 1, requires_grad: bool = False) -> dict[str, torch.Tensor]:
        """Rest pose, mean shape, at the origin: a dict of ``(B, ...)`` float32 tensors."""
        dev = self.faces.device
        return {
            k: torch.zeros((batch_size,) + s, dtype=torch.float32, device=dev).requires_grad_(requires_grad)
            for k, s in self.param_shapes().items()
        }

    def check_params(self, params: dict[str, torch.Tensor]) -> int:
        """Validate a parameter dict; returns the batch size. Raises ``ParameterError``."""
        shapes = self.param_shapes()
        unknown = set(params) - set(shapes)
        if unknown:
            raise ParameterError(f"{self.name}: unknown parameter(s) {sorted(unknown)}; expected {sorted(shapes)}")
        batch = None
        for k, v in params.items():
            if not isinstance(v, torch.Tensor):
                raise ParameterError(f"{self.name}: parameter '{k}' must be a torch.Tensor, got {type(v).__name__}")
            if v.dim() != 1 + len(shapes[k]) or tuple(v.shape[1:]) != shapes[k]:
                raise ParameterError(
                    f"{self.name}: parameter '{k}' has shape {tuple(v.shape)}, expected (B, {', '.join(map(str, shapes[k]))})"
                )
            if batch is None:
                batch = v.shape[0]
            elif v.shape[0] != batch:
                raise ParameterError(f"{self.name}: parameter '{k}' has batch {v.shape[0]}, others have {batch}")
        return batch or 1

    # -- evaluation ------------------------------------------------------------------------
    # (*args: Any, **params: Any): subclasses name the parameters they accept
    def forward(self, *args: Any, **params: Any) -> BodyOutput:  # pragma: no cover - abstract
        raise NotImplementedError

    def shape_tangent(self, betas: torch.Tensor) -> Any | None:
        """A first-order model of the shape-dependent part of ``forward`` about ``betas`` (1,
        num_betas), for ``forward(..., tangent=...)``, where that part is costly to differentiate
        (Anny's rest model). None (the default): it is cheap as it is (SMPL-X's blend shapes are
        linear), and ``forward`` takes no ``tangent``."""
        return None

    def rest_mesh(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Template: (V, 3) float32 vertices (rest pose, mean shape, canonical frame) and (F, 3) faces."""
        with torch.no_grad():
            out = self.forward(**self.zero_params(1))
        return out.vertices[0], self.faces

    # -- pose prior support ----------------------------------------------------------------
    def joint_limits(self) -> torch.Tensor:
        """(J, 3, 2) float32 radians: lower/upper bounds per axis-angle component of each body
        joint, used by the analytic pose prior. Default: +-pi (no limit)."""
        lim = torch.full((self.num_body_joints, 3, 2), torch.pi)
        lim[..., 0] = -torch.pi
        return lim

    def bend_joints(self) -> dict[str, tuple[int, int, float]]:
        """Elbow/knee bending prior: name -> (joint index in body_joint_names, axis, sign).
        ``sign * theta[axis] > 0`` is the anatomically impossible direction."""
        return {}
