"""The typed method configuration: every key, its type, its default and its range, in one place.

A method is one TOML file in ``core/fit/configs/`` (read by ``config.py``) that sets what
differs from the defaults below; ``prox-d`` and ``fz-tsv`` start from ``smplify-d`` with
``base = "smplify-d"``. Stages are a table of named stages, run in the order the files list
them (``[stages.body]``, ``[stages.depth]``, ...), and are addressed by name everywhere:
``stages.scene.weights.fz``, ``warm_start.stages = ["scene", "contact"]``.

Units: keypoint scales in colour pixels, distances in metres, angles in degrees where the key
says ``_deg``. Every energy term is a mean over its points (``docs/method.md``, "Energy
terms"), so weights do not depend on point counts.

Term weights are checked against the term registry (``term_registry.py``): a weight named after
a term that is not registered is an error, and a newly registered term can be weighted at once.
"""
from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field

from ..errors import ParameterError

PARAMETERS = ("global_orient", "transl", "body_pose", "betas")  # what a stage optimises by default
# SMPL-X's hands and face are held at rest unless a stage lists them in ``optimise`` (a body
# model without them ignores them). The same names as ``core.body.base.HAND_FACE_PARAMETERS``,
# written out so that this module needs only the standard library (a test checks they agree).
HAND_FACE_PARAMETERS = ("left_hand_pose", "right_hand_pose", "jaw_pose", "expression")
OPTIMISABLE = PARAMETERS + HAND_FACE_PARAMETERS  # what a stage may optimise


def _range(lo=None, hi=None, choices=None) -> dict:
    return {"lo": lo, "hi": hi, "choices": choices}


@dataclass
class SceneConfig:
    sdf_dim: int = field(default=128, metadata=_range(16, 512))  # scene SDF grid when computed (cached)


@dataclass
class TermsConfig:
    """Scales of the robust (Geman-McClure) terms and what they read."""

    kp_sigma: float = field(default=100.0, metadata=_range(1e-6))        # pixels
    s2m_sigma: float = field(default=0.2, metadata=_range(1e-6))         # metres, when s2m_noise_sigmas is 0
    # > 0: the scan -> mesh scale is this many depth-noise sigmas (scan_clean.noise_a / noise_b)
    # at the cleaned scan's median depth, at least s2m_sigma_min metres (7: about 10 cm at 3 m)
    s2m_noise_sigmas: float = field(default=7.0, metadata=_range(0.0, 100.0))
    s2m_sigma_min: float = field(default=0.01, metadata=_range(1e-6))
    m2s_sigma: float = field(default=0.2, metadata=_range(1e-6))         # metres: the body model's misfit, not noise
    fz_sigma: float = field(default=0.5, metadata=_range(1e-6))
    tsv_sigma: float = field(default=0.1, metadata=_range(1e-6))
    contact_sigma: float = field(default=0.05, metadata=_range(1e-6))
    contact_angle_deg: float = field(default=45.0, metadata=_range(0.0, 90.0))
    pose_limit_weight: float = field(default=1000.0, metadata=_range(0.0))  # beyond the joint limits
    # the pose prior pulls each leg to the nearer of rest and the seated start's leg (false: to rest)
    seated_prior: bool = True
    kp_zero_weight: list[int] = field(default_factory=lambda: [1, 8, 9, 12])  # BODY_25 neck, mid-hip, hips
    min_kp_conf: float = field(default=0.1, metadata=_range(0.0, 1.0))   # keypoints below: ignored
    # the shape prior's weight grows as the evidence shrinks: x (1 + shape_gain (1 - e)), with e in
    # [0, 1] the smaller of (cleaned scan points / shape_full_scan) and (confident keypoints / shape_full_keypoints)
    shape_gain: float = field(default=4.0, metadata=_range(0.0))
    shape_full_scan: int = field(default=3000, metadata=_range(1))
    shape_full_keypoints: int = field(default=15, metadata=_range(1, 25))
    # scan <-> body nearest points: "exact" k-d queries per evaluation, or "candidates" (the
    # k nearest found once per outer step, core/fit/correspondences.py)
    nearest: str = field(default="exact", metadata=_range(choices=("exact", "candidates")))
    nearest_k: int = field(default=8, metadata=_range(1, 64))
    volume: bool = True              # FZ / TSV on the body's internal points (false: on its vertices)
    scan_points: int = field(default=3000, metadata=_range(0))  # scan subset for the depth terms (0: all)
    # what the scan is matched to (s2m): "dense" the vertices, edge midpoints and face centroids;
    # "vertices" the vertices alone; "auto" the body model's choice (``BodyModel.scan_surface``)
    scan_surface: str = field(default="auto", metadata=_range(choices=("auto", "dense", "vertices")))


@dataclass
class VisibilityConfig:
    body_raycast: bool = True        # "facing the camera" refined by ray casting the body
    # only vertices inside the colour and depth images, and not where cleaning dropped scan
    # points that may be the person's, are visible (field_of_view.py)
    field_of_view: bool = True
    scene_occlusion: bool = False    # vertices hidden by the scene are not matched to the scan
    # ... except, in stages with ``sunk_visible``, those deeper inside the scene than this (m; 0:
    # none): hiding them would let a body sink into the furniture to hide the parts the scan does not show
    sunk_depth: float = field(default=0.02, metadata=_range(0.0, 1.0))


@dataclass
class TSVConfig:
    """The truncated shadow volume: points just behind the scan along the camera rays."""

    use: bool = False
    n_points: int = field(default=1024, metadata=_range(1))
    max_len: float = field(default=0.1, metadata=_range(1e-4, 2.0))   # metres behind the scan
    step: float = field(default=0.01, metadata=_range(1e-4, 1.0))
    max_points: int = field(default=3000, metadata=_range(0))         # subset for the terms (0: all)
    nearest: str = field(default="exact", metadata=_range(choices=("exact", "candidates")))


@dataclass
class ScanCleanConfig:
    """Cleaning the body scan before the fit (``scan_clean.py``): which tests run and their scales."""

    use: bool = True
    scene: bool = True               # drop points the known scene explains (on or behind its surface)
    flying: bool = True              # drop isolated points (flying pixels)
    off_body: bool = True            # drop points outside the keypoints' grown 2D box
    far: bool = True                 # drop points far from the scan's middle
    noise_a: float = field(default=0.0012, metadata=_range(0.0, 0.1))   # depth noise sigma(z) = a + b (z - 0.4)^2, m
    noise_b: float = field(default=0.0019, metadata=_range(0.0, 0.1))
    scene_sigmas: float = field(default=2.5, metadata=_range(0.0, 20.0))
    scene_min_margin: float = field(default=0.01, metadata=_range(0.0, 0.5))  # metres
    flying_radius: float = field(default=0.03, metadata=_range(1e-3, 0.5))    # metres
    flying_fraction: float = field(default=0.1, metadata=_range(0.0, 1.0))
    bbox_margin: float = field(default=0.15, metadata=_range(0.0, 5.0))       # of the box's larger side
    bbox_min_px: float = field(default=40.0, metadata=_range(0.0))
    bbox_min_conf: float = field(default=0.2, metadata=_range(0.0, 1.0))
    bbox_min_keypoints: int = field(default=4, metadata=_range(1, 25))
    max_extent: float = field(default=1.3, metadata=_range(0.1, 10.0))        # metres from the median
    min_kept: int = field(default=50, metadata=_range(0))   # fewer: undo the tests after the scene test
    # fewer points than this left after the scene test: the scan is not the person (a mask's edge
    # on the furniture, flying pixels) and the frame is fitted without depth
    min_points: int = field(default=30, metadata=_range(0))


@dataclass
class PlausibilityConfig:
    """The human range a fitted body must be in (``plausibility.py``)."""

    use: bool = True
    beta_bound_factor: float = field(default=1.2, metadata=_range(0.0))  # |beta| past this x the model's shape bound
    height_range: list[float] = field(default_factory=lambda: [0.9, 2.2])   # rest height, metres
    limit_margin: float = field(default=0.35, metadata=_range(0.0))          # radians past a joint limit
    # support (the scene's SDF): a body touches something (its nearest vertex within max_float
    # metres of the scene) and no vertex is deeper than max_sink metres inside it; 0: not checked.
    # The float bound sits above how far fits that are only a little off float over their seat
    # (docs/method.md, section D: support)
    max_float: float = field(default=0.15, metadata=_range(0.0))
    max_sink: float = field(default=0.10, metadata=_range(0.0))


@dataclass
class RecoveryConfig:
    """A warm-started frame that went wrong is fitted from a fresh start as well (``fitting.py``)."""

    use: bool = True
    max_keypoint_px: float = field(default=40.0, metadata=_range(0.0))  # median 2D error of confident keypoints
    max_jump: float = field(default=0.25, metadata=_range(0.0))         # mean joint move from the previous fit, m


@dataclass
class FreeZoneConfig:
    """Where hidden parts may go. The geometric provider's keys, the fitter's schedule keys
    (``reuse_within``, ``prefetch``: ``zone_schedule.py``), and FZNet's own (None: its default)."""

    provider: str = field(default="geometric", metadata=_range(choices=("geometric", "fznet")))
    dim: int = field(default=64, metadata=_range(8, 256))      # grid nodes per axis
    size: float = field(default=2.0, metadata=_range(0.1, 10.0))  # cube side, metres
    sdf_margin: float = 0.02
    floor_margin: float = 0.03
    carve_margin: float = 0.05
    stride: int = field(default=8, metadata=_range(1, 64))     # depth-image cell, pixels
    reach: float = field(default=0.4, metadata=_range(0.0))
    reuse_within: float = field(default=0.03, metadata=_range(0.0))  # keep a zone while the root moved less
    prefetch: bool = True            # build the next zone in the background (the second core)
    weights: str | None = None       # FZNet: a .pt path (None: the shipped weights)
    threshold: float | None = None
    scene_margin: float | None = None
    scene_check: str | None = field(default=None, metadata=_range(choices=("network", "sdf", "both")))
    refine: bool | None = None
    device: str | None = None
    threads: int | None = None

    GEOMETRIC = ("dim", "size", "sdf_margin", "floor_margin", "carve_margin", "stride", "reach")
    FZNET = ("dim", "size", "floor_margin", "weights", "threshold", "scene_margin", "scene_check", "refine",
             "device", "threads")

    def provider_args(self) -> dict:
        """The keyword arguments of the configured provider (FZNet's None fields left out)."""
        names = self.GEOMETRIC if self.provider == "geometric" else self.FZNET
        return {k: getattr(self, k) for k in names if getattr(self, k) is not None}


@dataclass
class InitWeights:
    keypoints: float = field(default=1.0, metadata=_range(0.0))      # 2D shoulders and hips
    depth_prior: float = field(default=1000.0, metadata=_range(0.0))


@dataclass
class InitConfig:
    """The start of a cold frame: a global orientation and translation from the torso."""

    depth_target: str = field(default="scan", metadata=_range(choices=("scan", "tsv")))
    max_iter: int = field(default=20, metadata=_range(1))
    flip_threshold_px: float = field(default=25.0, metadata=_range(0.0))  # shoulders closer: also turned 180 deg
    yaw_sweep_deg: float = field(default=30.0, metadata=_range(0.0, 360.0))  # headings tried (0: facing only)
    postures: list[str] = field(default_factory=lambda: ["upright", "supine", "left_side", "right_side"],
                                metadata=_range(choices=("upright", "supine", "prone", "left_side", "right_side")))
    # each sweep entry is moved across the view so its 2D torso centres on the detected one
    # before it is scored: the sweep compares postures and headings, not placements
    sweep_centred: bool = True
    # ... and, in a frame with a scan, scaled about its torso to the detected torso's 2D size,
    # by a factor in sweep_scale_range (a child is about 0.55 of the mean body, a tall adult
    # 1.3): the sweep compares postures, not sizes
    sweep_scaled: bool = True
    sweep_scale_range: list[float] = field(default_factory=lambda: [0.55, 1.3])
    # the sweep's best heading also starts at the size of its entry (younger or taller than the
    # mean body) when that entry's scale differs from 1 by sized_start_min or more
    sized_start: bool = True
    sized_start_min: float = field(default=0.1, metadata=_range(0.0, 1.0))
    always_flip: bool = True         # also fit the start turned 180 deg; the first stage picks
    world_up: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0])
    legs: list[str] = field(default_factory=lambda: ["straight", "seated"],
                            metadata=_range(choices=("straight", "seated")))  # leg templates of the starts
    # without a confident hip (init.torso_fixes_orientation) the 2D torso leaves the tilt free:
    # a start keeps its orientation (only its translation is fitted), and every posture starts
    orient_needs_hip: bool = True
    kabsch: bool = True              # also start from the rigid fit to the torso keypoints lifted onto the depth
    mirror_labels: bool = True       # also race starts fitted to the keypoints with left and right exchanged
    mirror_kabsch: bool = True       # with mirror_labels, the Kabsch start from the mirrored labels too
    # a body fitted to the mirrored labels wins only with a choice energy (below) under this
    # fraction of the best body's fitted to the labels as detected (detectors are mostly right)
    mirror_energy_ratio: float = field(default=0.8, metadata=_range(0.01, 1.0))
    # when the mirrored labels win a cold frame, the best body fitted to the labels as detected is
    # refitted (warm schedule) with one limb pair exchanged, each pair in turn; weighed like mirrored
    limb_labels: bool = True
    # ... and so is a cold frame's chosen body whose arms or legs cross over its midline (both far
    # ends less than this fraction of the shoulder / hip width on their own side: a detector's
    # swapped pair followed; keypoint_labels.crossed_limbs), for the crossed pairs (0: never)
    crossed_limb_ratio: float = field(default=0.5, metadata=_range(0.0, 1.0))
    # a cold frame's chosen body whose arm or leg misses its confident (init.kabsch_min_conf) elbow
    # / wrist or knee / ankle keypoint by more than this many pixels has that limb refitted from
    # rest and a few other starts (warm schedule); it wins if its choice energy is lower (0: never)
    refit_limb_px: float = field(default=25.0, metadata=_range(0.0))
    # terms left out of the energy that chooses between finished bodies (the hypotheses, and a
    # warm fit against its fresh start): PROX's contact term counts the contact-part vertices
    # whose normals face a scene surface, nearly 1 each however far away, so its level says how
    # many face one, not how well the body rests (support is the support check's job)
    choose_without: list[str] = field(default_factory=lambda: ["contact"])
    kabsch_min_conf: float = field(default=0.3, metadata=_range(0.0, 1.0))
    kabsch_radius_px: float = field(default=15.0, metadata=_range(1.0))
    kabsch_behind: float = field(default=0.06, metadata=_range(0.0, 0.5))  # joint centre behind the skin, m
    screen_iter: int = field(default=10, metadata=_range(0))  # race the starts this many iterations (0: whole stage)
    keep: int = field(default=2, metadata=_range(1, 16))      # best starts of the race that run the whole schedule
    # a kept start stops after the first stage when its choice energy there is over this many
    # times the lowest of the kept starts before it; it finishes after all when no finished body
    # is plausible (0: every kept start finishes)
    prune_ratio: float = field(default=2.0, metadata=_range(0.0))
    weights: InitWeights = field(default_factory=InitWeights)


@dataclass
class OptimConfig:
    """L-BFGS (strong-Wolfe line search) in outer steps; visibility is refreshed between them."""

    lr: float = field(default=1.0, metadata=_range(1e-9))
    max_iter: int = field(default=10, metadata=_range(1))       # iterations per outer step
    history: int = field(default=100, metadata=_range(1))
    max_outer: int = field(default=3, metadata=_range(1))       # outer steps per stage
    rel_tol: float = field(default=1e-4, metadata=_range(0.0))  # stop a stage below this change
    divergence_factor: float = field(default=100.0, metadata=_range(1.0))  # loss above: restore, flag
    threads: int = field(default=1, metadata=_range(0, 256))    # torch CPU threads per fit (0: torch's)
    # between refreshes, a free shape's costly part of the body model (Anny's rest model) is
    # taken to first order about the outer step's shape (BodyModel.shape_tangent); false: exact
    shape_tangent: bool = True


@dataclass
class WarmStartConfig:
    """A frame warm-started from the previous fit runs only these stages."""

    stages: list[str] | None = None   # stage names (None: all)
    max_outer: int = field(default=2, metadata=_range(1))
    max_gap: int = field(default=10, metadata=_range(1))        # frames; further apart: cold start
    freeze: list[str] = field(default_factory=lambda: ["betas"], metadata=_range(choices=OPTIMISABLE))
    # a warm frame's keypoints are mirrored when the previous fit's body matches them mirrored
    # with less than this fraction of the error as detected (0: never)
    mirror_ratio: float = field(default=0.6, metadata=_range(0.0, 1.0))
    # and a limb pair of its keypoints (the arms, the legs) is exchanged on its own when the
    # previous body matches that pair exchanged with less than this fraction of the error (0: never)
    limb_ratio: float = field(default=0.6, metadata=_range(0.0, 1.0))
    # the labels as they are also run the warm schedule from the doubted pair's joints at rest
    # (and seated legs; arms forward, back): after a frame fitted to a swap, the previous body
    # holds the pair crossed over the body, and a warm schedule from it does not uncross it
    limb_from_rest: bool = True
    # when the mask cannot tell the frame's people apart (flag ambiguous_person), fit the one the
    # previous body agrees with (false: the reader's pick, the most confident)
    previous_person: bool = True


@dataclass
class StageConfig:
    """One named stage: the parameters it optimises and the weights of its terms."""

    optimise: list[str] = field(default_factory=lambda: list(PARAMETERS), metadata=_range(choices=OPTIMISABLE))
    # optimised as well when the frame has a scan: there the depth terms place the body, while
    # without one only the 2D keypoints would move these (the root along the camera ray)
    optimise_with_scan: list[str] = field(default_factory=list, metadata=_range(choices=OPTIMISABLE))
    weights: dict[str, float] = field(default_factory=dict)    # term name -> weight (0: off)
    max_iter: int | None = field(default=None, metadata=_range(1))   # None: optim.max_iter
    max_outer: int | None = field(default=None, metadata=_range(1))  # None: optim's / warm_start's
    # with visibility.scene_occlusion, vertices sunk into the scene stay visible (visibility.sunk_depth)
    sunk_visible: bool = True


@dataclass
class MethodConfig:
    method: str = ""
    description: str = ""
    seed: int = field(default=0, metadata=_range(0))   # scan / TSV subsampling seed
    scene: SceneConfig = field(default_factory=SceneConfig)
    terms: TermsConfig = field(default_factory=TermsConfig)
    visibility: VisibilityConfig = field(default_factory=VisibilityConfig)
    tsv: TSVConfig = field(default_factory=TSVConfig)
    scan_clean: ScanCleanConfig = field(default_factory=ScanCleanConfig)
    plausibility: PlausibilityConfig = field(default_factory=PlausibilityConfig)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    freezone: FreeZoneConfig = field(default_factory=FreeZoneConfig)
    init: InitConfig = field(default_factory=InitConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    warm_start: WarmStartConfig = field(default_factory=WarmStartConfig)
    stages: dict[str, StageConfig] = field(default_factory=dict)

    def stage_list(self, warm: bool = False) -> list[tuple[str, StageConfig]]:
        """(name, stage) in run order; warm: only ``warm_start.stages``."""
        if warm and self.warm_start.stages is not None:
            return [(n, self.stages[n]) for n in self.warm_start.stages]
        return list(self.stages.items())

    def to_dict(self) -> dict:
        """Plain nested dicts and lists (for run.json)."""
        return dataclasses.asdict(self)


# -- building and checking ---------------------------------------------------------------------
def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


def _check_scalar(kind, value, key: str):
    """``value`` as ``kind`` (int, float, bool, str), or ``ParameterError`` naming ``key``."""
    if kind is bool:
        if not isinstance(value, bool):
            raise ParameterError(f"config key '{key}': expected true or false, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f"config key '{key}': expected an integer, got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"config key '{key}': expected a number, got {value!r}")
        value = float(value)
        if value != value or value in (float("inf"), float("-inf")):
            raise ParameterError(f"config key '{key}': expected a finite number, got {value!r}")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ParameterError(f"config key '{key}': expected a string, got {value!r}")
        return value
    raise TypeError(kind)


def _check_range(value, meta, key: str) -> None:
    lo, hi, choices = meta.get("lo"), meta.get("hi"), meta.get("choices")
    if choices is not None and value not in choices:
        raise ParameterError(f"config key '{key}': {value!r} is not one of {', '.join(map(str, choices))}")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            bounds = (f"from {lo} to {hi}" if lo is not None and hi is not None
                      else f"at least {lo}" if lo is not None else f"at most {hi}")
            raise ParameterError(f"config key '{key}': {value!r} is out of range ({bounds})")


def convert(hint, value, key: str, meta=None):
    """``value`` (plain TOML data) as the type ``hint``, checked against ``meta``'s range."""
    meta = meta or {}
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return convert(inner, value, key, meta)
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ParameterError(f"config key '{key}': expected a table, got {value!r}")
        return build(hint, value, key)
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise ParameterError(f"config key '{key}': expected a list, got {value!r}")
        out = [_check_scalar(args[0], v, key) for v in value]
        for v in out:
            _check_range(v, meta, key)
        return out
    if origin is dict:
        if not isinstance(value, dict):
            raise ParameterError(f"config key '{key}': expected a table, got {value!r}")
        return {str(k): convert(args[1], v, f"{key}.{k}", meta) for k, v in value.items()}
    out = _check_scalar(hint, value, key)
    _check_range(out, meta, key)
    return out


def build(cls, data: dict, prefix: str = ""):
    """An instance of dataclass ``cls`` from a dict; unknown keys and bad values name the key."""
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for k, v in data.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if k not in fields:
            raise ParameterError(f"config key '{key}': unknown key (known: {', '.join(fields)})")
        if cls is MethodConfig and k == "stages":
            if not isinstance(v, dict):
                raise ParameterError(f"config key '{key}': expected a table of named stages")
            kwargs[k] = {str(n): build(StageConfig, s if isinstance(s, dict) else _not_table(f"{key}.{n}", s),
                                       f"{key}.{n}") for n, s in v.items()}
        else:
            kwargs[k] = convert(hints[k], v, key, fields[k].metadata)
    return cls(**kwargs)


def _not_table(key, value):
    raise ParameterError(f"config key '{key}': expected a table, got {value!r}")


def validate(cfg: MethodConfig, where: str = "") -> MethodConfig:
    """Checks across keys: stages exist, weights name registered terms, warm stages exist."""
    from .term_registry import TERMS

    w = f"{where}: " if where else ""
    if not cfg.stages:
        raise ParameterError(f"{w}config needs at least one stage ([stages.<name>])")
    for name, st in cfg.stages.items():
        unknown = sorted(set(st.weights) - set(TERMS))
        if unknown:
            raise ParameterError(f"{w}config key 'stages.{name}.weights.{unknown[0]}': unknown term "
                                 f"(known: {', '.join(TERMS)})")
        for term, weight in st.weights.items():
            if weight < 0:
                raise ParameterError(f"{w}config key 'stages.{name}.weights.{term}': {weight!r} is negative")
    unknown = sorted(set(cfg.init.choose_without) - set(TERMS))
    if unknown:
        raise ParameterError(f"{w}config key 'init.choose_without': unknown term '{unknown[0]}' "
                             f"(known: {', '.join(TERMS)})")
    r = cfg.init.sweep_scale_range
    if len(r) != 2 or not 0.0 < r[0] <= 1.0 <= r[1]:
        raise ParameterError(f"{w}config key 'init.sweep_scale_range': {r!r} must be [lo, hi] with "
                             "0 < lo <= 1 <= hi")
    if 0.0 < cfg.init.prune_ratio < 1.0:
        raise ParameterError(f"{w}config key 'init.prune_ratio': {cfg.init.prune_ratio!r} must be 0 (off) or at "
                             "least 1 (a ratio to the lowest choice energy)")
    if cfg.warm_start.stages is not None:
        for n in cfg.warm_start.stages:
            if n not in cfg.stages:
                raise ParameterError(f"{w}config key 'warm_start.stages': no stage '{n}' "
                                     f"(stages: {', '.join(cfg.stages)})")
    return cfg
