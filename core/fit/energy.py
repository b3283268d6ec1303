"""The energy of one stage: the weighted terms of the term registry evaluated on the body model.

``FrameContext`` gathers what a frame contributes (keypoints, scan, TSV, camera, scene prep) as
tensors and indices, once per frame; ``Energy`` combines a stage's weights with it, keeps the
per-outer-step visibility, and records per-term values and forward times (every evaluation; the
backward pass is timed as a whole by the caller). Which terms exist, what each needs and how it
is evaluated is ``term_registry.py``'s business.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch

from ..body.base import CONTACT_PARTS, BodyModel
from ..body.volume_points import internal_points
from ..geometry.nearest import NearestIndex
from . import terms as T
from .config_schema import MethodConfig
from .correspondences import Correspondences
from .field_of_view import LostCells, in_view
from .init import LEG_TEMPLATES
from .scan_clean import clean_scan, noise_sigma
from .term_registry import TERMS, Evaluation

if TYPE_CHECKING:
    from ..freezone.geometric import FreeZone
    from .camera import Camera
    from .scene_prep import ScenePrep


def seated_leg_mode(model: BodyModel) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """The pose prior's seated leg (``terms.seated_prior``): ((L, 2) int64 hip and knee joint
    indices of each leg, (1, 2, 3) radians the seated start's hip and knee, ``LEG_TEMPLATES``),
    or (None, None) for a model without those joints. Both legs' seated rotations are the same
    (a flexion about +x), so one mode serves both."""
    names = list(model.body_joint_names)
    seated = LEG_TEMPLATES["seated"]
    legs = [[names.index(f"{side}_{j}") for j in ("hip", "knee")] for side in ("left", "right")
            if f"{side}_hip" in names and f"{side}_knee" in names]
    if not legs:
        return None, None
    mode = torch.tensor([[seated["left_hip"], seated["left_knee"]]], dtype=torch.float32)
    return torch.tensor(legs, dtype=torch.long), mode


@dataclass(eq=False)
class FrameContext:
    """Per-frame data for the energies. World frame, metres; keypoints in colour pixels.

    keypoints: (25, 3) tensor or None. kp_weights: (25,). scan: (N, 3) tensor (subsampled,
    N may be 0) with ``scan_index`` (None when empty); scan_mean_distance: metres from the
    camera. tsv: (K, 3) tensor or None, with ``tsv_index``. camera_center: (3,) tensor.
    contact_idx: (C,) long body vertices of the contact parts; nonhead: (V,) bool.
    edges (E, 2) and surface_faces (F', 3): the edges and faces whose midpoints and centroids
    join the vertices in the surface the scan is matched to (``terms.scan_surface``; both
    empty when it is the vertices alone).
    """

    model: BodyModel
    prep: ScenePrep
    camera: Camera
    cfg: MethodConfig
    keypoints: torch.Tensor | None
    kp_weights: torch.Tensor
    scan: torch.Tensor
    scan_index: NearestIndex | None
    scan_mean_distance: float
    tsv: torch.Tensor | None
    tsv_index: NearestIndex | None
    camera_center: torch.Tensor
    contact_idx: torch.Tensor
    nonhead: torch.Tensor
    faces_np: np.ndarray
    edges: torch.Tensor
    surface_faces: torch.Tensor
    freezone: FreeZone | None = None
    flags: list = field(default_factory=list)
    scan_clean: np.ndarray | None = None      # (M, 3) float64 world: the whole cleaned scan (before subsampling)
    scan_report: dict = field(default_factory=dict)   # ``scan_clean.clean_scan``'s counts
    # image cells where cleaning dropped points that may be the person's (``field_of_view.py``)
    scan_lost: LostCells | None = None
    shape_gain: float = 1.0   # the shape prior's weight factor from the evidence (``shape_gain``)
    s2m_sigma: float = 0.2    # metres: the scan -> mesh term's scale (``scan_scale``)
    # the keypoints as detected, whether ``keypoints`` holds them with left and right
    # exchanged, and the limb pairs exchanged on top (``keypoint_labels.py``)
    keypoints_detected: torch.Tensor | None = None
    labels_mirrored: bool = False
    limb_swaps: tuple = ()


def scan_scale(scan: np.ndarray, camera, cfg: MethodConfig) -> float:
    """The scan -> mesh term's Geman-McClure scale, metres: ``terms.s2m_noise_sigmas`` depth-noise
    sigmas at the median camera depth of ``scan`` ((M, 3) world, the cleaned scan), at least
    ``terms.s2m_sigma_min``; the fixed ``terms.s2m_sigma`` when s2m_noise_sigmas is 0 or the scan
    is empty."""
    tcfg = cfg.terms
    if tcfg.s2m_noise_sigmas <= 0 or len(scan) == 0:
        return float(tcfg.s2m_sigma)
    z = float(np.median(camera.to_cam_np(np.asarray(scan, np.float64))[:, 2]))
    return max(tcfg.s2m_noise_sigmas * float(noise_sigma(np.array([z]), cfg.scan_clean)[0]), tcfg.s2m_sigma_min)


def shape_gain(n_scan: int, n_keypoints: int, tcfg) -> float:
    """The shape prior's weight factor, 1 with full evidence up to 1 + ``tcfg.shape_gain`` with
    none: ``n_scan`` cleaned scan points and ``n_keypoints`` confident keypoints."""
    e = min(1.0, n_scan / tcfg.shape_full_scan, n_keypoints / tcfg.shape_full_keypoints)
    return 1.0 + tcfg.shape_gain * (1.0 - max(0.0, e))


def make_context(frame, prep, model, cfg: MethodConfig, flags, rng) -> FrameContext:
    """Tensors and k-d trees of a frame (see ``FrameContext``); ``rng`` subsamples the scan."""
    tcfg = cfg.terms
    kp = None
    if frame.keypoints is not None:
        k = np.asarray(frame.keypoints, np.float32).copy()
        k[~np.isfinite(k).all(1)] = 0.0
        k[k[:, 2] < tcfg.min_kp_conf, 2] = 0.0
        if (k[:, 2] > 0).sum() >= 2:
            kp = torch.as_tensor(k)
    dropped: dict = {}
    scan, scan_report = clean_scan(frame.scan_world, prep.camera, prep.mesh_raycaster(),
                                   kp.numpy() if kp is not None else None, cfg.scan_clean, dropped=dropped)
    # dropped points that may be the person's: the depth terms leave their pixels alone
    lost = [dropped[t] for t in ("off_body", "far") if t in dropped]
    lost_cells = LostCells.of_points(np.concatenate(lost), prep.camera) if lost else None
    clean = scan
    n = tcfg.scan_points
    if n and len(scan) > n:
        scan = scan[np.sort(rng.choice(len(scan), n, replace=False))]
    cam_c = prep.camera.center_world
    scan_t = torch.as_tensor(scan, dtype=torch.float32)
    V = model.num_vertices
    nonhead = torch.ones(V, dtype=torch.bool)
    nonhead[model.parts["head"]] = False
    contact = torch.unique(torch.cat([model.parts[p] for p in CONTACT_PARTS]))
    surface = tcfg.scan_surface if tcfg.scan_surface != "auto" else getattr(model, "scan_surface", "dense")
    if surface == "dense":
        edges, surface_faces = T.unique_edges(model.faces), model.faces
    else:
        edges, surface_faces = torch.zeros((0, 2), dtype=torch.long), model.faces[:0]
    return FrameContext(
        model=model, prep=prep, camera=prep.camera, cfg=cfg, keypoints=kp, keypoints_detected=kp,
        kp_weights=T.keypoint_weights(tuple(tcfg.kp_zero_weight)),
        scan=scan_t, scan_index=NearestIndex(scan) if len(scan) else None,
        scan_mean_distance=float(np.linalg.norm(scan - cam_c, axis=1).mean()) if len(scan) else 0.0,
        tsv=None, tsv_index=None, camera_center=torch.as_tensor(cam_c, dtype=torch.float32),
        contact_idx=contact, nonhead=nonhead, faces_np=model.faces.cpu().numpy(),
        edges=edges, surface_faces=surface_faces, flags=flags, scan_clean=clean, scan_report=scan_report,
        scan_lost=lost_cells, shape_gain=shape_gain(len(clean), int((kp[:, 2] > 0).sum()) if kp is not None else 0, tcfg),
        s2m_sigma=scan_scale(clean, prep.camera, cfg))


class Energy:
    """Weighted sum of a stage's terms. ``weights``: term name -> weight (0 or absent: off); a
    term whose needs the frame does not meet (``term_registry.py``) is off too."""

    def __init__(self, ctx: FrameContext, weights: dict, params: dict, sunk_visible: bool = False):
        self.ctx = ctx
        available = {"keypoints": ctx.keypoints is not None, "scan": ctx.scan_index is not None,
                     "tsv": ctx.tsv is not None, "zone": ctx.freezone is not None}
        self.w = {k: float(v) for k, v in weights.items()
                  if float(v) != 0.0 and all(available[n] for n in TERMS[k].needs)}
        if "shape" in self.w:
            self.w["shape"] *= ctx.shape_gain
        self.terms = [t for t in TERMS.values() if t.name in self.w]  # registry order
        self.params = params
        self.tcfg = ctx.cfg.terms
        self.vcfg = ctx.cfg.visibility
        self.sunk_visible = sunk_visible   # the stage's ``sunk_visible`` (config_schema.StageConfig)
        self.volume = self.tcfg.volume
        self.limits = ctx.model.joint_limits()
        self.leg_joints, self.leg_modes = seated_leg_mode(ctx.model) if self.tcfg.seated_prior else (None, None)
        self.bend = ctx.model.bend_joints()
        self.faces_t = ctx.model.faces
        self.vis_idx = torch.zeros(0, dtype=torch.long)
        self.dense_vis_idx = torch.zeros(0, dtype=torch.long)
        self.vis_nonhead_idx = torch.zeros(0, dtype=torch.long)
        self.contact_normals: torch.Tensor | None = None   # set by ``refresh``
        self.tangent = None   # the shape's first-order model until the next refresh (``refresh``)
        self.last_terms: dict = {}
        self.term_seconds: dict = {}
        self.evaluations = 0
        trees = {}
        if ctx.scan_index is not None:
            trees["m2s"] = ctx.scan_index.tree
        if ctx.tsv_index is not None:
            trees["m2sv"] = ctx.tsv_index.tree
        depth_mode, tsv_mode = self.tcfg.nearest, ctx.cfg.tsv.nearest
        self.corr = Correspondences({"s2m": depth_mode, "m2s": depth_mode, "sv2m": tsv_mode, "m2sv": tsv_mode},
                                    self.tcfg.nearest_k, trees)

    def body_points(self, verts: torch.Tensor) -> torch.Tensor:
        """(P, 3) the points the FZ / TSV terms match: internal points (volume) or vertices."""
        return internal_points(verts[None], self.ctx.model.volume_pairs)[0] if self.volume else verts

    def forward(self, tangent=None):
        """The body at ``params``; with ``tangent`` (``BodyModel.shape_tangent``) its shape to first order."""
        return self.ctx.model(**self.params, tangent=tangent) if tangent is not None else self.ctx.model(**self.params)

    def refresh(self) -> None:
        """Recompute visibility (and contact normals) from the current parameters, and, when the
        shape is optimised and ``optim.shape_tangent`` is on, the shape's first-order model that
        the evaluations until the next refresh use (``BodyModel.shape_tangent``)."""
        betas = self.params.get("betas")
        self.tangent = (self.ctx.model.shape_tangent(betas)
                        if self.ctx.cfg.optim.shape_tangent and betas is not None and betas.requires_grad else None)
        with torch.no_grad():
            out = self.forward()
            v = out.vertices[0]
            n = T.vertex_normals(v, self.faces_t)
        self.last_root_vertices = (out.joints[0, 0], v)  # for whoever plans ahead (zone_schedule)
        if any(t.visibility for t in self.terms):
            scene_rc = self.ctx.prep.raycaster if self.vcfg.scene_occlusion else None
            view = (in_view(v.numpy(), self.ctx.camera, getattr(self.ctx.prep, "calibration", None),
                            lost=self.ctx.scan_lost) if self.vcfg.field_of_view else None)
            sunk = (self.ctx.prep.sdf_np(v.numpy()) < -self.vcfg.sunk_depth
                    if scene_rc is not None and self.vcfg.sunk_depth > 0 and self.sunk_visible else None)
            vis = T.visible_vertices(v.numpy(), self.ctx.faces_np, n.numpy(), self.ctx.camera.center_world,
                                     body_raycast=self.vcfg.body_raycast, scene_raycaster=scene_rc, in_view=view,
                                     sunk=sunk)
            vis_t = torch.as_tensor(vis)
            self.vis_idx = torch.nonzero(vis_t).reshape(-1)
            e, f = self.ctx.edges, self.ctx.surface_faces
            dense_vis = torch.cat([vis_t, vis_t[e].all(1), vis_t[f].all(1)])
            self.dense_vis_idx = torch.nonzero(dense_vis).reshape(-1)
            self.vis_nonhead_idx = torch.nonzero(vis_t & self.ctx.nonhead).reshape(-1)
        self.contact_normals = n[self.ctx.contact_idx]
        c, corr = self.ctx, self.corr
        if "s2m" in self.w and corr.uses_candidates("s2m"):
            corr.refresh("s2m", c.scan, T.dense_surface(v, c.edges, c.surface_faces)[self.dense_vis_idx])
        if "m2s" in self.w and corr.uses_candidates("m2s"):
            corr.refresh("m2s", v[self.vis_nonhead_idx], c.scan)
        if ("sv2m" in self.w or "m2sv" in self.w) and corr.uses_candidates("sv2m", "m2sv"):
            bp = self.body_points(v)
            corr.refresh("sv2m", c.tsv, bp)
            corr.refresh("m2sv", bp, c.tsv)

    def __call__(self) -> torch.Tensor:
        clock = time.perf_counter
        secs = self.term_seconds
        t0 = clock()
        out = self.forward(self.tangent)
        verts, body25 = out.vertices[0], out.body25[0]
        if not bool(torch.isfinite(verts).all()):
            self.evaluations += 1
            return verts.sum() * float("nan")  # the optimiser's guard takes it from here
        secs["model"] = secs.get("model", 0.0) + clock() - t0
        ev = Evaluation(self, self.params, verts, body25, out.joints[0])
        vals = {}
        for term in self.terms:
            if term.body_points and ev.points is None:
                s = clock()
                ev.points = self.body_points(verts)
                secs["internal_points"] = secs.get("internal_points", 0.0) + clock() - s
            s = clock()
            vals[term.name] = term.fn(ev)
            secs[term.name] = secs.get(term.name, 0.0) + clock() - s
        total = verts.new_zeros(())
        for k, v in vals.items():
            total = total + self.w[k] * v
        self.last_terms = {k: float(v.detach()) for k, v in vals.items()}
        self.evaluations += 1
        return total
