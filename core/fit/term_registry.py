"""The terms a stage can weight: name -> what it needs and how it is evaluated.

Each term is a function of one ``Evaluation`` (the body posed by the current parameters, the
frame's data, the stage's visibility) returning a 0-d tensor; the maths lives in ``terms.py``
as pure functions, these adapters only pick their inputs. A term is left out of a stage,
whatever its weight, when the frame lacks what it ``needs``:

* ``keypoints``: 2D keypoints (at least two confident ones);
* ``scan``: depth points of the person;
* ``tsv``: truncated-shadow-volume points;
* ``zone``: a free zone for this stage.

Terms are evaluated, and their weighted values summed, in the order they are registered here.
A new term is one function with ``@register_term("name")`` and a weight in a method's stage
(``[stages.scene.weights] name = 1.0``); the config accepts a weight for every registered term.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Protocol, cast

import torch

from ..body.base import HAND_FACE_PARAMETERS
from . import terms as T
from .correspondences import Correspondences

NEEDS = ("keypoints", "scan", "tsv", "zone")


@dataclass(frozen=True)
class Term:
    name: str
    fn: Callable
    needs: frozenset
    visibility: bool = False    # reads the visible vertices (refreshed once per outer step)
    body_points: bool = False   # reads the FZ / TSV body points (internal points or vertices)


TERMS: dict[str, Term] = {}


def register_term(name: str, needs=(), visibility: bool = False, body_points: bool = False):
    """Decorator: register ``fn(ev: Evaluation) -> 0-d tensor`` as term ``name``."""
    unknown = set(needs) - set(NEEDS)
    if unknown:
        raise ValueError(f"term '{name}': unknown needs {sorted(unknown)} (known: {', '.join(NEEDS)})")

    def deco(fn):
        TERMS[name] = Term(name, fn, frozenset(needs), visibility, body_points)
        return fn
    return deco


def unregister_term(name: str) -> None:
    TERMS.pop(name, None)


class EnergyState(Protocol):
    """What the terms read of an ``Energy`` (``energy.py``, which imports this module): the frame
    context ``ctx`` (a ``FrameContext``), the correspondences, the pose-prior data, the faces and
    the visibility refreshed once per outer step (``contact_normals`` None until the first one)."""

    ctx: Any
    corr: Correspondences
    limits: torch.Tensor
    leg_joints: torch.Tensor | None   # the seated prior's legs and mode (energy.seated_leg_mode)
    leg_modes: torch.Tensor | None
    bend: dict
    faces_t: torch.Tensor
    vis_idx: torch.Tensor
    dense_vis_idx: torch.Tensor
    vis_nonhead_idx: torch.Tensor
    contact_normals: torch.Tensor | None


@dataclass
class Evaluation:
    """One evaluation of a stage's energy. World frame, metres.

    energy: the ``Energy`` (frame context ``ctx``, visibility indices, correspondences).
    params: name -> (1, n) tensors. verts: (V, 3). body25: (25, 3). joints: (J, 3) the model's
    skeleton (row 0 the root). points: (P, 3) the FZ / TSV body points, set before the first term
    that reads them (those registered with ``body_points``, which therefore take it as set).
    """

    energy: EnergyState
    params: dict
    verts: torch.Tensor
    body25: torch.Tensor
    joints: torch.Tensor
    points: torch.Tensor | None = None

    @property
    def ctx(self):
        return self.energy.ctx

    @property
    def terms_cfg(self):
        return self.energy.ctx.cfg.terms

    def sq(self, pair: str):
        """The squared-nearest-distance function of a correspondence pair (``correspondences.py``)."""
        return lambda x, y: self.energy.corr.sq(pair, x, y)


@register_term("keypoints", needs=("keypoints",))
def _keypoints(ev: Evaluation):
    c = ev.ctx
    return T.keypoints_2d(c.camera.project(ev.body25), c.keypoints, c.kp_weights, ev.terms_cfg.kp_sigma)


@register_term("pose_prior")
def _pose_prior(ev: Evaluation):
    e = ev.energy
    return T.pose_prior_term(ev.params["body_pose"], e.limits, ev.terms_cfg.pose_limit_weight, e.leg_modes, e.leg_joints)


@register_term("bending")
def _bending(ev: Evaluation):
    return T.bending_term(ev.params["body_pose"], ev.energy.bend)


@register_term("shape")
def _shape(ev: Evaluation):
    return T.shape_term(ev.params["betas"], bound=ev.ctx.model.shape_bound)


@register_term("hands_face")
def _hands_face(ev: Evaluation):
    return T.hands_face_term(ev.params, HAND_FACE_PARAMETERS)


@register_term("s2m", needs=("scan",), visibility=True)
def _s2m(ev: Evaluation):
    c, e = ev.ctx, ev.energy
    surface = T.dense_surface(ev.verts, c.edges, c.surface_faces)[e.dense_vis_idx]
    return T.s2m(c.scan, surface, c.s2m_sigma, sq=ev.sq("s2m"))


@register_term("m2s", needs=("scan",), visibility=True)
def _m2s(ev: Evaluation):
    return T.m2s(ev.verts[ev.energy.vis_nonhead_idx], ev.ctx.scan, ev.terms_cfg.m2s_sigma, sq=ev.sq("m2s"))


@register_term("ray", needs=("scan",), visibility=True)
def _ray(ev: Evaluation):
    c = ev.ctx
    return T.ray_distance(ev.verts[ev.energy.vis_idx], c.camera_center, c.scan_mean_distance)


@register_term("sdf")
def _sdf(ev: Evaluation):
    return T.sdf_penetration(ev.verts, ev.ctx.prep.sdf_lookup)


@register_term("contact")
def _contact(ev: Evaluation):
    c, tc = ev.ctx, ev.terms_cfg
    # contact_normals: set by Energy.refresh, which the optimiser runs before every outer step
    normals = cast(torch.Tensor, ev.energy.contact_normals)
    return T.contact(ev.verts[c.contact_idx], normals, c.prep, tc.contact_sigma, tc.contact_angle_deg)


@register_term("fz", needs=("zone",), body_points=True)
def _fz(ev: Evaluation):
    return T.free_zone(cast(torch.Tensor, ev.points), ev.ctx.freezone, ev.terms_cfg.fz_sigma)


@register_term("sv2m", needs=("tsv",), body_points=True)
def _sv2m(ev: Evaluation):
    return T.tsv_to_body(cast(torch.Tensor, ev.points), ev.ctx.tsv, ev.terms_cfg.tsv_sigma, sq=ev.sq("sv2m"))


@register_term("m2sv", needs=("tsv",), body_points=True)
def _m2sv(ev: Evaluation):
    return T.body_to_tsv(cast(torch.Tensor, ev.points), ev.ctx.tsv, ev.terms_cfg.tsv_sigma, sq=ev.sq("m2sv"))
