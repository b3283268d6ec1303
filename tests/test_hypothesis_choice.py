"""The energy that chooses between finished bodies: the last stage's final loss less the
weighted terms of ``init.choose_without`` (``fitting._stage_record``), by default contact."""
from types import SimpleNamespace

import pytest

from core.errors import ParameterError
from core.fit.config import load_config
from core.fit.fitting import _choice, _stage_record
from core.fit.optimizer import StageReport


def _energy(cfg, weights: dict, terms: dict):
    """What ``_stage_record`` reads of an ``Energy``: its weights, last terms and config."""
    return SimpleNamespace(w=weights, last_terms=terms, ctx=SimpleNamespace(cfg=cfg))


def _report(final: float) -> StageReport:
    return StageReport(losses=[2.0 * final, final], evaluations=7, stopped="converged")


def test_the_choice_leaves_the_weighted_contact_term_out():
    # 1e3 * 0.3 of contact, 2e4 * 1e-3 of s2m, 20 of keypoints: whole energy 340, choice 40
    cfg = load_config("prox-d")
    assert cfg.init.choose_without == ["contact"]
    rec = _stage_record("contact", _report(340.0),
                        _energy(cfg, {"contact": 1e3, "s2m": 2e4, "keypoints": 1.0},
                                {"contact": 0.3, "s2m": 1e-3, "keypoints": 20.0}))
    assert rec["losses"][-1] == 340.0
    assert rec["choice"] == pytest.approx(40.0)
    assert _choice([{"name": "init"}, rec]) == pytest.approx(40.0)


def test_a_stage_without_the_term_or_with_nothing_left_out_chooses_by_its_whole_energy():
    cfg = load_config("prox-d", ["init.choose_without=[]"])
    energy = _energy(cfg, {"contact": 1e3, "keypoints": 1.0}, {"contact": 0.3, "keypoints": 20.0})
    assert _stage_record("contact", _report(320.0), energy)["choice"] == 320.0
    cfg = load_config("smplify-d")
    rec = _stage_record("refine", _report(55.0), _energy(cfg, {"keypoints": 1.0}, {"keypoints": 55.0}))
    assert rec["choice"] == 55.0
    assert _choice([]) == float("inf")


def test_an_unknown_term_to_leave_out_is_an_error_naming_the_key():
    with pytest.raises(ParameterError, match="init.choose_without.*'contakt'"):
        load_config("fz-tsv", ['init.choose_without=["contakt"]'])
