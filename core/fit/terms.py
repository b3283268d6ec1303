"""The energy terms of SMPLify-D, PROX-D and ours (docs/method.md, sections C and D), one function each.

Every term is a MEAN over its points (docs/method.md, section G: sums make weights depend on point counts),
returns a 0-d torch tensor and is differentiable w.r.t. the moving (body) inputs. All points are
world frame, metres, unless a docstring says pixels.

Geman-McClure: ``gm(r2, s) = s^2 r2 / (r2 + s^2)`` on SQUARED residuals ``r2``; ~r^2 for r << s,
saturating at s^2 for r >> s.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from ..body.pose_prior import bending_prior, pose_prior
from ..geometry.nearest import NearestIndex
from .correspondences import exact_sq

KD_WORKERS = 1  # single-threaded k-d queries: the point counts are small, threads cost more


def index_sq(x: torch.Tensor, index: NearestIndex) -> tuple[torch.Tensor, torch.Tensor]:
    """(N,) squared distance from ``x`` (N, 3) to the nearest point of a fixed ``NearestIndex``,
    and the (N,) indices; differentiable w.r.t. ``x``."""
    idx = torch.as_tensor(index.tree.query(x.detach().cpu().numpy(), k=1, workers=KD_WORKERS)[1])
    y = index._targets(x.dtype, x.device)[idx]
    return ((x - y) ** 2).sum(-1), idx


# BODY_25 indices whose 2D keypoint weight is 0 (neck 1, mid-hip 8, hips 9 and 12): OpenPose
# places them differently from the body models' joints (docs/method.md, section D).
ZERO_WEIGHT_BODY25 = (1, 8, 9, 12)


def gm(r2: torch.Tensor, sigma: float) -> torch.Tensor:
    """Geman-McClure on squared residuals ``r2`` (any shape), scale ``sigma`` (residual units)."""
    s2 = float(sigma) ** 2
    return s2 * r2 / (r2 + s2)


def keypoint_weights(zero=ZERO_WEIGHT_BODY25) -> torch.Tensor:
    """(25,) float32 per-joint weights of the 2D keypoint term (0 on ``zero``, else 1)."""
    w = torch.ones(25)
    w[list(zero)] = 0.0
    return w


def keypoints_2d(pred_px: torch.Tensor, keypoints: torch.Tensor, joint_weights: torch.Tensor,
                 sigma: float = 100.0) -> torch.Tensor:
    """2D keypoint term, pixels^2.

    pred_px: (25, 2) projected BODY_25 keypoints of the body, colour pixels.
    keypoints: (25, 3) OpenPose (x, y, confidence), colour pixels (mirrored frame).
    joint_weights: (25,) per-joint weights. Returns mean over joints of
    ``conf * w * gm(|pred - kp|^2, sigma)``.
    """
    r2 = ((pred_px - keypoints[:, :2]) ** 2).sum(-1)
    return (keypoints[:, 2] * joint_weights * gm(r2, sigma)).mean()


def s2m(scan_world: torch.Tensor, visible_vertices: torch.Tensor, sigma: float = 0.2, sq=exact_sq) -> torch.Tensor:
    """Scan -> mesh, m^2: mean over scan points (N, 3) of gm(squared distance to the nearest
    visible body surface point (K, 3)). ``sq(x, y)`` -> (N,) squared nearest distances (default:
    exact, a k-d tree per call; the energy passes its ``Correspondences``)."""
    if len(visible_vertices) == 0 or len(scan_world) == 0:
        return visible_vertices.sum() * 0.0
    return gm(sq(scan_world, visible_vertices), sigma).mean()


def m2s(vertices: torch.Tensor, scan_world: torch.Tensor, sigma: float = 0.5, sq=exact_sq) -> torch.Tensor:
    """Mesh -> scan, m^2: mean over body vertices (K, 3) (visible, non-head) of gm(squared distance
    to the nearest scan point (N, 3), fixed); ``sq`` as in ``s2m``."""
    if len(vertices) == 0 or len(scan_world) == 0:
        return vertices.sum() * 0.0
    return gm(sq(vertices, scan_world), sigma).mean()


def pose_prior_term(body_pose: torch.Tensor, limits: torch.Tensor, limit_weight: float = 100.0,
                    leg_modes: torch.Tensor | None = None, leg_joints: torch.Tensor | None = None) -> torch.Tensor:
    """Analytic pose prior (``core.body.pose_prior``): body_pose (1, 3J) radians -> rad^2; with
    ``leg_modes`` / ``leg_joints`` each leg is pulled to the nearer of rest and those modes."""
    return pose_prior(body_pose, limits, limit_weight=limit_weight, leg_modes=leg_modes, leg_joints=leg_joints).mean()


def bending_term(body_pose: torch.Tensor, bend_joints: dict) -> torch.Tensor:
    """Elbow/knee hyper-extension prior, mean over the bending joints of exp(sign theta)^2."""
    if not bend_joints:
        return body_pose.sum() * 0.0
    return bending_prior(body_pose, bend_joints).mean() / len(bend_joints)


def shape_term(betas: torch.Tensor, bound: float = 0.5, bound_weight: float = 100.0) -> torch.Tensor:
    """Shape L2: sum of betas^2 plus a steep penalty beyond +-``bound`` (Anny's phenotypes live in
    [0, 1], betas = phenotype - 0.5)."""
    return (betas.pow(2).sum(-1) + bound_weight * torch.relu(betas.abs() - bound).pow(2).sum(-1)).mean()


def hands_face_term(params: dict, names) -> torch.Tensor:
    """Pull of SMPL-X's hands, jaw and expression towards rest (zero: the model file's mean
    hand, a neutral face), rad^2 / coefficient^2: the sum over ``names`` (those in ``params``)
    of the mean square of each parameter's (1, n) values. 0 when ``params`` has none of them."""
    total = params["betas"].new_zeros(())
    for name in names:
        if name in params and params[name].numel():
            total = total + params[name].pow(2).mean()
    return total


def sdf_penetration(vertices: torch.Tensor, sdf_lookup) -> torch.Tensor:
    """PROX-D penetration, metres: mean over body vertices (V, 3) of |sdf| where sdf < 0
    (``sdf_lookup``: (V, 3) -> (V,) trilinear scene SDF)."""
    return torch.relu(-sdf_lookup(vertices)).mean()


def contact(vertices: torch.Tensor, vertex_normals: torch.Tensor, prep, sigma: float = 0.05,
            max_angle_deg: float = 45.0) -> torch.Tensor:
    """PROX-D contact term (unitless, in [0, 1)).

    vertices: (C, 3) contact-part body vertices; vertex_normals: (C, 3) their unit normals
    (detached). For each, the nearest scene vertex (k-d tree of ``prep``); pairs whose normals are
    within ``max_angle_deg`` (parallel or anti-parallel) count. Returns the sum over those pairs
    of r^2 / (r^2 + sigma^2), divided by C (a fixed denominator keeps it continuous).
    """
    if len(vertices) == 0:
        return vertices.sum() * 0.0
    d2, idx = index_sq(vertices, prep.nearest)
    sn = prep.normals_t(vertices.dtype)[idx]
    cos = (sn * vertex_normals).sum(-1).abs()
    keep = (cos >= math.cos(math.radians(max_angle_deg))).to(vertices.dtype)
    return (keep * d2 / (d2 + sigma ** 2)).sum() / len(vertices)


def free_zone(points: torch.Tensor, fz, sigma: float = 0.5) -> torch.Tensor:
    """FZ term, m^2: mean over body points (P, 3) (internal points, or vertices for the surface
    ablation) of gm(distance to the free zone ``fz``^2, sigma), distance by trilinear lookup of
    the zone's precomputed distance field (0 inside the zone)."""
    d = fz.distance(points)
    return gm(d * d, sigma).mean()


def tsv_to_body(points: torch.Tensor, tsv_world: torch.Tensor, sigma: float = 0.1, sq=exact_sq) -> torch.Tensor:
    """TSV -> body (sv2m), m^2: mean over the fixed TSV points (K, 3) of gm(squared distance to
    the nearest body point of ``points`` (P, 3), the moving internal points). ``sq`` as in ``s2m``."""
    if len(tsv_world) == 0 or len(points) == 0:
        return points.sum() * 0.0
    return gm(sq(tsv_world, points), sigma).mean()


def body_to_tsv(points: torch.Tensor, tsv_world: torch.Tensor, sigma: float = 0.1, sq=exact_sq) -> torch.Tensor:
    """Body -> TSV (m2sv), m^2: mean over the body points (P, 3) of gm(squared distance to the
    nearest TSV point (K, 3), fixed). ``sq`` as in ``s2m``."""
    if len(tsv_world) == 0 or len(points) == 0:
        return points.sum() * 0.0
    return gm(sq(points, tsv_world), sigma).mean()


def ray_distance(visible_vertices: torch.Tensor, camera_center: torch.Tensor,
                 scan_mean_distance: float) -> torch.Tensor:
    """Depth consistency along camera rays, m^2: (mean distance of the visible body vertices from
    the camera - mean distance of the scan points from it)^2. (The reference term is the
    signed difference; squared it has a minimum where the two agree instead of pushing the body
    away without bound.)"""
    if len(visible_vertices) == 0:
        return visible_vertices.sum() * 0.0
    d = torch.linalg.vector_norm(visible_vertices - camera_center, dim=-1).mean()
    return (d - scan_mean_distance) ** 2


def depth_prior(root_world: torch.Tensor, target_world: torch.Tensor, camera) -> torch.Tensor:
    """Init-stage prior pulling the root's camera depth to the target's (scan or TSV mean), m^2.
    root_world, target_world: (3,)."""
    zr = camera.to_cam(root_world[None])[0, 2]
    zt = camera.to_cam(target_world[None])[0, 2]
    return (zr - zt) ** 2


# -- geometry helpers for the terms ------------------------------------------------------------
def vertex_normals(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """(V, 3) unit area-weighted vertex normals of a mesh (V, 3) with faces (F, 3)."""
    tri = vertices[faces]
    fn = torch.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=-1)
    n = torch.zeros_like(vertices).index_add_(0, faces.reshape(-1), fn.repeat_interleave(3, 0))
    return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def unique_edges(faces: torch.Tensor) -> torch.Tensor:
    """(E, 2) long unique undirected edges of a triangle mesh (F, 3), sorted (smaller index
    first, rows in lexicographic order). In numpy, each edge coded as one integer ``a * n + b``:
    ``torch.unique(dim=0)`` took 0.6 s per frame on SMPL-X's 20,908 faces, this a few ms."""
    f = faces.detach().cpu().numpy().astype(np.int64).reshape(-1, 3)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    if not len(e):
        return torch.zeros((0, 2), dtype=torch.long, device=faces.device)
    n = int(e.max()) + 1
    code = np.unique(e[:, 0] * n + e[:, 1])
    return torch.as_tensor(np.stack([code // n, code % n], 1), device=faces.device)


def dense_surface(verts: torch.Tensor, edges: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """(V + E + F, 3) surface samples of a posed mesh: vertices, edge midpoints, face centroids
    (about 4x the vertex density, so scan -> body distances are not floored by the vertex
    spacing of a coarse mesh). Differentiable."""
    return torch.cat([verts, 0.5 * (verts[edges[:, 0]] + verts[edges[:, 1]]), verts[faces].mean(1)])


def visible_vertices(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray,
                     camera_center: np.ndarray, body_raycast: bool = True,
                     scene_raycaster=None, eps: float = 0.01, in_view: np.ndarray | None = None,
                     sunk: np.ndarray | None = None) -> np.ndarray:
    """(V,) bool visibility of body vertices from the camera (world frame).

    Facing the camera (normal . (camera - v) > 0); with ``in_view`` ((V,) bool,
    ``field_of_view.in_view``) also inside the images; with ``body_raycast`` also not hidden by the
    body itself (first hit of the ray camera -> vertex); with ``scene_raycaster`` also not hidden
    by the scene, except the vertices ``sunk`` ((V,) bool) into it: the scene hides what is behind
    the furniture, and a part inside it that it hid would escape the scan terms that push it out.
    Computed on detached data once per outer step.
    """
    v = np.asarray(vertices, np.float64)
    to_cam = camera_center[None] - v
    vis = (np.asarray(normals, np.float64) * to_cam).sum(1) > 0
    if in_view is not None:
        vis &= np.asarray(in_view, bool)
    if body_raycast and vis.any():
        from ..geometry.raycast import RayCaster

        rc = RayCaster(v, faces)
        idx = np.flatnonzero(vis)
        vis[idx] = rc.visible(v[idx], camera_center, eps=eps)
    if scene_raycaster is not None and vis.any():
        idx = np.flatnonzero(vis if sunk is None else vis & ~np.asarray(sunk, bool))
        vis[idx] = scene_raycaster.visible(v[idx], camera_center, eps=eps)
    return vis
