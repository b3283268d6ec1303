"""The synthetic people are humans by the plausibility check's own measure: their rest heights
are kept to ``HEIGHT_RANGE``, which lies inside the check's default range with a margin."""
import numpy as np
import torch

from core.fit.config_schema import PlausibilityConfig
from core.fit.plausibility import check_body, rest_height
from core.synth.poses import HEIGHT_RANGE, draw_betas, within_height


def _draws(model, count: int, seed: int) -> list[torch.Tensor]:
    """Betas drawn as ``place_body`` draws them, before the height is kept in range."""
    rng = np.random.default_rng(seed)
    return [draw_betas(model, rng) for _ in range(count)]


def test_range_inside_the_check_with_margin():
    lo, hi = PlausibilityConfig().height_range
    assert lo + 0.1 <= HEIGHT_RANGE[0] < HEIGHT_RANGE[1] <= hi - 0.1


def test_heights_kept_in_range_and_in_range_draws_unchanged(anny_model):
    lo, hi = HEIGHT_RANGE
    moved = 0
    for betas in _draws(anny_model, 60, seed=5):
        before = rest_height(anny_model, betas)
        kept = within_height(anny_model, betas, lo, hi)
        after = rest_height(anny_model, kept)
        assert lo <= after <= hi
        if lo <= before <= hi:
            assert torch.equal(kept, betas)
        else:
            moved += 1
            # Moved towards the mean along the same direction, and only as far as needed: the
            # height ends within a centimetre of the bound it was past.
            scale = float((kept / betas)[betas != 0].mean())
            assert 0.0 < scale < 1.0
            assert torch.allclose(kept, betas * scale, atol=1e-6)
            bound = lo if before < lo else hi
            assert abs(after - bound) < 0.01
    # The uniform draw does leave the range (children and giants), so the test exercises both paths.
    assert moved >= 3


def test_true_bodies_pass_the_check(anny_model):
    cfg = PlausibilityConfig()
    lo, hi = cfg.height_range
    failed_before = 0
    for betas in _draws(anny_model, 60, seed=11):
        if not lo <= rest_height(anny_model, betas) <= hi:
            failed_before += 1   # a toddler or a giant: the check would call the truth implausible
        kept = within_height(anny_model, betas, *HEIGHT_RANGE)
        params = {"betas": kept, "body_pose": torch.zeros(1, 3 * anny_model.num_body_joints)}
        assert check_body(anny_model, params, cfg) == []
    assert failed_before >= 1
