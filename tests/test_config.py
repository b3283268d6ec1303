"""The typed method configs: defaults in one place, bases, named stages, errors naming the key,
and the term registry (a new term is one function and one config line)."""
from __future__ import annotations

import pytest

from core.errors import FZError, ParameterError
from core.fit.config import ALIASES, COMPARED, CONFIG_DIR, METHODS, load_config, parse_assignment
from core.fit.config_schema import MethodConfig


def test_every_method_config_loads_and_the_ablations_change_fz_tsv():
    cfgs = {m: load_config(m) for m in METHODS}
    assert sorted(p.stem for p in CONFIG_DIR.glob("*.toml")) == sorted(METHODS)
    assert COMPARED == ("fz-tsv", "prox-d", "smplify-d") and set(COMPARED) <= set(METHODS)
    assert list(cfgs["smplify-d"].stages) == ["body", "depth", "refine"]
    assert list(cfgs["prox-d"].stages) == list(cfgs["fz-tsv"].stages) == ["body", "depth", "refine", "scene", "contact"]
    # the skin's penetration term only in the last stage; the ablation drops it
    assert [n for n, s in cfgs["fz-tsv"].stages.items() if s.weights.get("sdf", 0) > 0] == ["contact"]
    assert all(s.weights.get("sdf", 0) == 0 for s in cfgs["fz-tsv-no-sdf"].stages.values())
    assert all(s.weights.get("fz", 0) == 0 for s in cfgs["fz-tsv-no-fz"].stages.values())
    assert cfgs["fz-tsv"].stages["scene"].weights["fz"] > 0
    assert cfgs["fz-tsv-no-tsv"].tsv.use is False and cfgs["fz-tsv"].tsv.use is True
    assert cfgs["fz-tsv-no-vm"].terms.volume is False and cfgs["fz-tsv"].terms.volume is True
    assert cfgs["fz-tsv-no-fz"].method == "fz-tsv-no-fz"
    assert cfgs["fz-tsv"].warm_start.stages == ["scene", "contact"]


def test_bases_share_what_they_do_not_change():
    """prox-d and fz-tsv build on smplify-d: its first three stages and its defaults carry over."""
    s, p, f = load_config("smplify-d"), load_config("prox-d"), load_config("fz-tsv")
    for name in ("body", "depth"):
        assert p.stages[name] == s.stages[name] == f.stages[name]
    assert f.stages["refine"].weights == {**s.stages["refine"].weights, "sv2m": 8e4, "m2sv": 100.0}
    assert p.optim == s.optim == f.optim and p.terms == s.terms
    assert s.freezone == MethodConfig().freezone  # untouched defaults


def test_aliases_name_the_same_config():
    for old, new in ALIASES.items():
        assert load_config(old) == load_config(new)
    assert load_config("ours").method == "fz-tsv"


def test_overrides_address_stages_by_name():
    cfg = load_config("fz-tsv", ["stages.scene.weights.fz=1e5", "optim.max_iter=3", "init.depth_target=scan",
                                 "stages.*.max_iter=2", "warm_start.stages=[\"contact\"]"])
    assert cfg.stages["scene"].weights["fz"] == 1e5 and cfg.optim.max_iter == 3
    assert cfg.init.depth_target == "scan" and cfg.warm_start.stages == ["contact"]
    assert all(st.max_iter == 2 for st in cfg.stages.values())
    assert [n for n, _ in cfg.stage_list(warm=True)] == ["contact"]
    assert parse_assignment("a.b=[1, 2]") == ("a.b", [1, 2])


@pytest.mark.parametrize("override, words", [
    ("optim.max_itr=5", ["optim.max_itr", "unknown key"]),
    ("optim.max_iter=abc", ["optim.max_iter", "integer"]),
    ("freezone.dim=100000", ["freezone.dim", "out of range"]),
    ("optim.max_iter=0", ["optim.max_iter", "out of range"]),
    ("stages.scene.weights.fz=-1", ["stages.scene.weights.fz", "negative"]),
    ("stages.scene.weights.bogus=1", ["stages.scene.weights.bogus", "unknown term"]),
    ("stages.nosuch.weights.fz=1", ["stages.nosuch.weights.fz", "no stage"]),
    ("nosuch.table.x=1", ["nosuch.table.x", "unknown key"]),
    ("tsv.use=1", ["tsv.use", "true or false"]),
    ("terms.nearest=fastest", ["terms.nearest", "not one of"]),
    ("warm_start.stages=[\"nosuch\"]", ["warm_start.stages", "no stage"]),
    ("init.postures=[\"upright\", \"handstand\"]", ["init.postures", "not one of"]),
    ("init.sweep_scale_range=[1.2, 1.3]", ["init.sweep_scale_range", "0 < lo <= 1 <= hi"]),
])
def test_bad_overrides_fail_with_one_line_naming_the_key(override, words):
    with pytest.raises(ParameterError) as e:
        load_config("fz-tsv", [override])
    msg = str(e.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


def test_the_command_line_rejects_a_typo_with_one_line(tmp_path, capsys):
    from core.cli import main

    assert main(["fit", "--data", str(tmp_path), "--recording", "R", "--method", "fz-tsv", "--out",
                 str(tmp_path / "o"), "--set", "optim.max_itr=5"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "optim.max_itr" in err[0]


def test_config_files_with_errors_name_the_file(tmp_path):
    bad = tmp_path / "mine.toml"
    bad.write_text('base = "smplify-d"\nmethod = "mine"\n[optim]\nmax_itr = 3\n')
    with pytest.raises(FZError) as e:
        load_config(str(bad))
    assert str(bad) in str(e.value) and "optim.max_itr" in str(e.value)
    with pytest.raises(ParameterError, match="no such config file"):
        load_config(str(tmp_path / "missing.toml"))
    with pytest.raises(ParameterError, match="unknown method"):
        load_config("no-such-method")


def test_a_user_method_file_builds_on_a_shipped_one(tmp_path):
    mine = tmp_path / "mine.toml"
    mine.write_text('base = "fz-tsv"\nmethod = "mine"\n[stages.scene.weights]\nfz = 2e5\n'
                    '[set]\n"stages.*.weights.ray" = 0.0\n')
    cfg = load_config(str(mine))
    assert cfg.method == "mine" and cfg.stages["scene"].weights["fz"] == 2e5
    assert all(st.weights.get("ray", 0.0) == 0.0 for st in cfg.stages.values())
