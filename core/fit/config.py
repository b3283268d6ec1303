"""Method config files: ``core/fit/configs/<method>.toml`` -> a checked ``MethodConfig``.

A file sets what differs from the defaults of ``config_schema.py``. It may start from another method
with ``base = "<method>"`` (tables merge key by key; a stage the base has is changed, a new one
is appended) and change single keys with a ``[set]`` table of dotted keys, which is how the
ablations are written (``"stages.*.weights.fz" = 0.0``; ``*`` means every stage). The command
line changes a loaded config the same way: ``--set stages.scene.weights.fz=1e5`` (values are
TOML literals: numbers, true/false, "strings", [lists]; a bare word is taken as a string).
Unknown keys, wrong types and values out of range are errors that name the key.
"""
from __future__ import annotations

import copy
import dataclasses
import tomllib
import typing
from pathlib import Path

from ..errors import InputFileError, ParameterError
from .config_schema import MethodConfig, StageConfig, build, validate

CONFIG_DIR = Path(__file__).resolve().parent / "configs"

# Every method: the baselines, the paper's method, its ablations (the order of tables).
METHODS = ("smplify-d", "prox-d", "fz-tsv", "fz-tsv-no-fz", "fz-tsv-no-tsv", "fz-tsv-no-vm", "fz-tsv-fznet",
           "fz-tsv-one-start", "fz-tsv-raw-scan", "fz-tsv-any-body", "fz-tsv-no-recovery", "fz-tsv-fixed-scales",
           "fz-tsv-no-support", "fz-tsv-same-labels", "fz-tsv-one-posture",
           "fz-tsv-whole-energy", "fz-tsv-fixed-root", "fz-tsv-no-fov", "fz-tsv-no-mirror-kabsch",
           "fz-tsv-no-sdf", "fz-tsv-no-limb-labels", "fz-tsv-no-cold-limb-labels",
           "fz-tsv-no-previous-person", "fz-tsv-scene-hides-sunk", "fz-tsv-no-limb-refit",
           "fz-tsv-rest-prior", "fz-tsv-no-prune", "fz-tsv-uncentred-sweep",
           "fz-tsv-unsized-sweep", "fz-tsv-no-crossed-limbs", "fz-tsv-no-limb-rest")
# The three methods users compare, the paper's first (Compare Methods, the figure, the demo).
COMPARED = ("fz-tsv", "prox-d", "smplify-d")
# Older names, kept for scripts: "ours" was the paper's method before it had a descriptive id.
ALIASES = {"ours": "fz-tsv", "ours-no-fz": "fz-tsv-no-fz", "ours-no-tsv": "fz-tsv-no-tsv",
           "ours-no-vm": "fz-tsv-no-vm", "ours-fznet": "fz-tsv-fznet"}


def canonical_method(name: str) -> str:
    """The method id of a name or alias (``"ours"`` -> ``"fz-tsv"``); other names unchanged."""
    return ALIASES.get(name, name)


def config_path(method: str) -> Path:
    """``configs/<method>.toml`` (aliases resolved); ``ParameterError`` for an unknown method."""
    path = CONFIG_DIR / f"{canonical_method(method)}.toml"
    if not path.is_file():
        raise ParameterError(f"unknown method '{method}'; choose one of {', '.join(METHODS)} "
                             f"(or a config .toml path)")
    return path


def _read(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise InputFileError(path, f"malformed TOML ({e})") from e
    except OSError as e:
        raise InputFileError(path, f"cannot read ({e})") from e


def _resolve(method_or_path) -> Path:
    text = str(method_or_path)
    if text.endswith(".toml"):
        p = Path(text)
        if not p.is_file():
            raise ParameterError(f"no such config file {p}")
        return p
    return config_path(text)


def _raw(path: Path, seen: tuple = ()) -> dict:
    """The file's tables with its ``base`` merged under them and its ``[set]`` applied."""
    if path.resolve() in seen:
        raise InputFileError(path, "config base cycle")
    raw = _read(path)
    base = raw.pop("base", None)
    sets = raw.pop("set", {})
    if not isinstance(sets, dict):
        raise InputFileError(path, "[set] must be a table of dotted keys")
    if base is not None:
        raw = deep_merge(_raw(config_path(str(base)), (*seen, path.resolve())), raw)
    try:
        for k, v in _flatten(sets).items():
            set_key(raw, k, v)
    except ParameterError as e:
        raise InputFileError(path, str(e)) from None
    return raw


def load_config(method_or_path, overrides=None) -> MethodConfig:
    """The checked config of a method name (``"fz-tsv"``, or an alias such as ``"ours"``) or a
    TOML file path, with ``base`` resolved, its ``[set]`` table applied, then ``overrides`` (a
    dict of dotted key -> value, or a list of ``"key=value"`` strings)."""
    path = _resolve(method_or_path)
    raw = _raw(path)
    if overrides:
        items = overrides.items() if isinstance(overrides, dict) else (parse_assignment(s) for s in overrides)
        for k, v in items:
            set_key(raw, k, v)
    try:
        cfg = build(MethodConfig, raw)
    except ParameterError as e:
        if overrides:
            raise
        raise InputFileError(path, str(e)) from None
    return validate(cfg, str(path) if not overrides else "")


def _flatten(table: dict, prefix: str = "") -> dict:
    """``[set]`` tables may be written flat (quoted dotted keys) or nested; flatten to dotted keys."""
    out = {}
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_flatten(v, key))
        else:
            out[key] = v
    return out


def deep_merge(a: dict, b: dict) -> dict:
    """A copy of ``a`` with ``b`` merged in (tables recursively, anything else replaced)."""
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
    """``"stages.scene.weights.fz=1e5"`` -> ("stages.scene.weights.fz", 100000.0)."""
    if "=" not in text:
        raise ParameterError(f"--set '{text}': expected key=value (e.g. stages.scene.weights.fz=1e5)")
    key, value = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ParameterError(f"--set '{text}': empty key")
    return key, parse_value(value.strip())


def set_key(raw: dict, dotted: str, value) -> None:
    """Set ``raw[a][b]... = value`` for ``dotted = "a.b..."``, checking every part against the
    schema of ``MethodConfig``: an unknown key is an error naming it. ``stages.<name>`` must be
    a stage of the method (``*``: every stage); ``stages.<name>.weights.<term>`` may add a term."""
    parts = dotted.split(".")
    if not all(parts):
        raise ParameterError(f"config key '{dotted}': empty part")
    if parts[0] == "stages":
        stages = raw.setdefault("stages", {})
        if len(parts) < 3:
            raise ParameterError(f"config key '{dotted}': expected stages.<name>.<key>")
        names = list(stages) if parts[1] == "*" else [parts[1]]
        for n in names:
            if n not in stages:
                raise ParameterError(f"config key '{dotted}': no stage '{n}' (stages: {', '.join(stages)})")
            _set_in(stages[n], StageConfig, parts[2:], value, dotted)
        return
    _set_in(raw, MethodConfig, parts, value, dotted)


def _set_in(node: dict, cls, parts: list, value, dotted: str) -> None:
    head, rest = parts[0], parts[1:]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if head not in fields or (cls is MethodConfig and head == "stages"):
        raise ParameterError(f"config key '{dotted}': unknown key '{head}' (known: {', '.join(fields)})")
    hint = typing.get_type_hints(cls)[head]
    if not rest:
        node[head] = copy.deepcopy(value)
        return
    if dataclasses.is_dataclass(hint):
        _set_in(node.setdefault(head, {}), hint, rest, value, dotted)
    elif typing.get_origin(hint) is dict and len(rest) == 1:
        node.setdefault(head, {})[rest[0]] = copy.deepcopy(value)
    else:
        raise ParameterError(f"config key '{dotted}': '{head}' is a value, not a table")
