"""Method configurations: one readable TOML file per method in ``core/fit/configs/``.

A config is a nested dict (see ``configs/ours.toml`` for every key, documented there). A file may
start from another with ``base = "<method>"`` and change it with a ``[set]`` table of dotted keys
(``"stages.*.weights.fz" = 0.0``; ``*`` means every element of a list), which is how the ablations
are written. The command line changes a loaded config the same way:
``--set stages.3.weights.sv2m=200`` (values are TOML literals: numbers, true/false, "strings",
[lists]; a bare word is taken as a string).
"""
from __future__ import annotations

import copy
import tomllib
from pathlib import Path

from ..errors import InputFileError, ParameterError

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
METHODS = ("smplify-d", "prox-d", "ours", "ours-no-fz", "ours-no-tsv", "ours-no-vm", "ours-fznet")


def config_path(method: str) -> Path:
    """``configs/<method>.toml``; ``ParameterError`` for an unknown method."""
    path = CONFIG_DIR / f"{method}.toml"
    if not path.is_file():
        known = sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))
        raise ParameterError(f"unknown method '{method}'; choose one of {', '.join(known)}")
    return path


def _read(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise InputFileError(path, f"malformed TOML ({e})") from e
    except OSError as e:
        raise InputFileError(path, f"cannot read ({e})") from e


def load_config(method_or_path, overrides=None) -> dict:
    """The config of a method name (``"ours"``) or a TOML file path, with ``base`` resolved, its
    ``[set]`` table applied, then ``overrides`` (a dict of dotted key -> value, or a list of
    ``"key=value"`` strings)."""
    p = Path(str(method_or_path))
    if p.suffix == ".toml" and not p.is_file():
        raise ParameterError(f"no such config file {p}")
    path = p if p.suffix == ".toml" and p.is_file() else config_path(str(method_or_path))
    cfg = _read(path)
    seen = {path.resolve()}
    base = cfg.pop("base", None)
    if base is not None:
        base_path = config_path(base)
        if base_path.resolve() in seen:
            raise InputFileError(path, f"config base cycle through '{base}'")
        merged = load_config(base)
        sets = cfg.pop("set", {})
        merged = deep_merge(merged, cfg)
        for k, v in _flatten_set(sets).items():
            set_key(merged, k, v)
        cfg = merged
    else:
        for k, v in _flatten_set(cfg.pop("set", {})).items():
            set_key(cfg, k, v)
    if overrides:
        items = overrides.items() if isinstance(overrides, dict) else (parse_assignment(s) for s in overrides)
        for k, v in items:
            set_key(cfg, k, v)
    validate(cfg, path)
    return cfg


def _flatten_set(table: dict, prefix: str = "") -> dict:
    """``[set]`` tables may be written flat (quoted dotted keys) or nested; flatten to dotted keys."""
    out = {}
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_flatten_set(v, key))
        else:
            out[key] = v
    return out


def deep_merge(a: dict, b: dict) -> dict:
    """A copy of ``a`` with ``b`` merged in (dicts recursively, anything else replaced)."""
    out = copy.deepcopy(a)
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def parse_value(text: str):
    """A TOML literal (``200``, ``1e3``, ``true``, ``"x"``, ``[1, 2]``); a bare word is a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_assignment(text: str) -> tuple[str, object]:
    """``"stages.3.weights.sv2m=200"`` -> ("stages.3.weights.sv2m", 200)."""
    if "=" not in text:
        raise ParameterError(f"--set '{text}': expected key=value (e.g. stages.3.weights.sv2m=200)")
    key, value = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ParameterError(f"--set '{text}': empty key")
    return key, parse_value(value.strip())


def set_key(cfg: dict, dotted: str, value) -> None:
    """Set ``cfg[a][b][...] = value`` for ``dotted = "a.b..."``; integer parts index lists, ``*``
    every element. Intermediate tables must exist (a typo is an error, not a new key), except the
    last part of a path into a table (new keys, e.g. a weight a stage did not list, are allowed)."""
    parts = dotted.split(".")
    _set(cfg, parts, value, dotted)


def _set(node, parts, value, dotted):
    head, rest = parts[0], parts[1:]
    if isinstance(node, list):
        if head == "*":
            targets = range(len(node))
        else:
            try:
                i = int(head)
            except ValueError:
                raise ParameterError(f"config key '{dotted}': '{head}' must be a list index or *") from None
            if not -len(node) <= i < len(node):
                raise ParameterError(f"config key '{dotted}': index {i} out of range (the list has {len(node)})")
            targets = [i]
        for i in targets:
            if rest:
                _set(node[i], rest, value, dotted)
            else:
                node[i] = copy.deepcopy(value)
        return
    if not isinstance(node, dict):
        raise ParameterError(f"config key '{dotted}': '{head}' is below a value, not a table")
    if not rest:
        node[head] = copy.deepcopy(value)
        return
    if head not in node:
        raise ParameterError(f"config key '{dotted}': no table '{head}' (known: {', '.join(map(str, node))})")
    _set(node[head], rest, value, dotted)


KNOWN_WEIGHTS = {"keypoints", "pose_prior", "bending", "shape", "s2m", "m2s", "sdf", "contact", "fz",
                 "sv2m", "m2sv", "ray"}
KNOWN_PARAMS = {"global_orient", "transl", "body_pose", "betas"}


def validate(cfg: dict, path=None) -> None:
    """Check the keys the fitter relies on; ``ParameterError`` naming the problem."""
    where = f"{path}: " if path else ""
    stages = cfg.get("stages")
    if not isinstance(stages, list) or not stages:
        raise ParameterError(f"{where}config needs a non-empty [[stages]] list")
    for i, st in enumerate(stages):
        unknown = set(st.get("weights", {})) - KNOWN_WEIGHTS
        if unknown:
            raise ParameterError(f"{where}stage {i}: unknown weight(s) {sorted(unknown)}; known: {sorted(KNOWN_WEIGHTS)}")
        bad = set(st.get("optimise", [])) - KNOWN_PARAMS
        if bad:
            raise ParameterError(f"{where}stage {i}: unknown parameter(s) {sorted(bad)} in 'optimise'")
    for k in ("terms", "optim", "init"):
        if not isinstance(cfg.get(k), dict):
            raise ParameterError(f"{where}config needs a [{k}] table")
    for table in ("terms", "tsv"):
        mode = cfg.get(table, {}).get("nearest", "exact")
        if mode not in ("exact", "candidates"):
            raise ParameterError(f"{where}{table}.nearest must be 'exact' or 'candidates', got {mode!r}")
    bad = set(cfg.get("warm_start", {}).get("freeze", [])) - KNOWN_PARAMS
    if bad:
        raise ParameterError(f"{where}warm_start.freeze: unknown parameter(s) {sorted(bad)}")
