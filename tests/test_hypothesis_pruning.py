"""Kept starts that fall far behind stop early (``init.prune_ratio``, ``fitting._fit_hypotheses``):
a start stops after the first stage when its choice energy there is over the ratio times the
lowest of the starts before it, and the stopped ones finish after all when no finished body is
plausible.

The stages are stand-ins with known choice energies, so the test checks the bookkeeping (who
runs which stage, who is chosen, what the diagnostics say), not an optimiser."""
from types import SimpleNamespace

import pytest
import torch

from core.errors import ParameterError
from core.fit import fitting
from core.fit.config import load_config
from core.fit.optimizer import StageReport

# the choice energy each start ends each stage with; "race" is its race loss
ENERGIES = {
    0: {"race": 1.0, "body": 10.0, "depth": 10.0, "refine": 10.0},
    1: {"race": 2.0, "body": 15.0, "depth": 25.0, "refine": 5.0},   # 1.5 x after body; later stages do not count
    2: {"race": 3.0, "body": 20.0, "depth": 8.0, "refine": 8.0},    # mirrored: 20 / 0.8 = 2.5 x after body
}


def _fake_stages(monkeypatch, implausible=()):
    """Replace the optimiser stage and the plausibility checks; returns the (start, stage) log."""
    ran = []

    def run_stage(ctx, model, cfg, name, st, params, zones, warm, flags, ahead=None, race_iter=0, freeze=()):
        start = int(params["id"])
        stage = "race" if race_iter else name
        ran.append((start, stage))
        energy = SimpleNamespace(w={}, last_terms={}, ctx=SimpleNamespace(cfg=cfg), evaluations=1, term_seconds={})
        return StageReport(losses=[ENERGIES[start][stage]], evaluations=1, stopped="converged"), energy, 0.0

    monkeypatch.setattr(fitting, "_run_stage", run_stage)
    monkeypatch.setattr(fitting, "check_body", lambda model, q, pcfg: ["too tall"] if int(q["id"]) in implausible else [])
    monkeypatch.setattr(fitting, "_support_reasons", lambda ctx, model, q, cfg: [])
    return ran


def _fit(cfg):
    ctx = SimpleNamespace(keypoints=None, keypoints_detected=None, labels_mirrored=False, limb_swaps=())
    candidates = [(f"start {i}", {"id": torch.tensor(float(i))}, i == 2) for i in ENERGIES]
    diagnostics: dict = {}
    timings: dict = {"stages": {}, "evaluations": {}, "terms": {}}
    chosen = fitting._fit_hypotheses(ctx, None, cfg, cfg.stage_list(False), candidates[0][1], candidates, None,
                                     False, [], timings, [], diagnostics)
    return int(chosen["id"]), diagnostics["hypotheses"]


def _stages_of(ran, start):
    return [stage for s, stage in ran if s == start]


def test_starts_far_behind_after_the_first_stage_stop_there(monkeypatch):
    ran = _fake_stages(monkeypatch)
    chosen, hyp = _fit(load_config("smplify-d", ["init.prune_ratio=2"]))
    assert _stages_of(ran, 0) == ["race", "body", "depth", "refine"]
    assert _stages_of(ran, 1) == ["race", "body", "depth", "refine"]   # 2.5 x after depth is not asked
    assert _stages_of(ran, 2) == ["race", "body"]                # mirrored: 25 against 10 after body
    assert hyp["pruned"] == [{"start": "start 2", "after": "body", "ratio": 2.5}]
    assert chosen == 1
    assert [f["start"] for f in hyp["finished"]] == ["start 0", "start 1"]


def test_off_every_kept_start_finishes_and_the_lowest_wins(monkeypatch):
    ran = _fake_stages(monkeypatch)
    chosen, hyp = _fit(load_config("smplify-d", ["init.prune_ratio=0"]))
    assert chosen == 1                                           # 5 at the end, below 10 and 8 / 0.8
    assert all(_stages_of(ran, s)[1:] == ["body", "depth", "refine"] for s in ENERGIES)
    assert "pruned" not in hyp


def test_with_no_plausible_body_finished_the_stopped_starts_finish_too(monkeypatch):
    ran = _fake_stages(monkeypatch, implausible={0, 1})
    chosen, hyp = _fit(load_config("smplify-d", ["init.prune_ratio=2"]))
    assert chosen == 2                                           # the only plausible one
    assert _stages_of(ran, 2) == ["race", "body", "depth", "refine"]   # resumed where it stopped
    assert "pruned" not in hyp
    assert sorted(f["start"] for f in hyp["finished"]) == ["start 0", "start 1", "start 2"]


def test_a_ratio_below_one_is_an_error_naming_the_key():
    with pytest.raises(ParameterError, match="init.prune_ratio"):
        load_config("fz-tsv", ["init.prune_ratio=0.5"])
