"""Typed, frozen configs with YAML files and dotted command-line overrides.

A config is a frozen dataclass whose fields are scalars, tuples or nested config dataclasses.
`apply_overrides(cfg, {"sac.actor_lr": "1e-4"})` returns a new config, coercing strings to the
field's type; unknown keys raise a ValueError that lists the valid ones.
"""
from __future__ import annotations

import dataclasses
import math
import typing
from pathlib import Path
from typing import Any

import yaml


def _is_config(x) -> bool:
    return dataclasses.is_dataclass(x) and not isinstance(x, type)


def _field_types(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def flat_keys(cfg) -> list[str]:
    """Every overridable dotted key of a config."""
    out = []
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if _is_config(v):
            out += [f"{f.name}.{k}" for k in flat_keys(v)]
        else:
            out.append(f.name)
    return out


def describe(cfg) -> list[tuple[str, str, Any]]:
    """(dotted key, type name, value) of every overridable key of a config, for --help."""
    out = []
    types = _field_types(type(cfg))
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if _is_config(v):
            out += [(f"{f.name}.{k}", t, x) for k, t, x in describe(v)]
        else:
            tp = types[f.name]
            name = getattr(tp, "__name__", None) if typing.get_origin(tp) is None else None
            out.append((f.name, name or str(tp).replace("typing.", ""), list(v) if isinstance(v, tuple) else v))
    return out


def to_dict(cfg) -> dict[str, Any]:
    """Nested plain dict (tuples as lists), for YAML/JSON."""
    out = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        out[f.name] = to_dict(v) if _is_config(v) else (list(v) if isinstance(v, tuple) else v)
    return out


def _coerce(value: Any, tp: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is typing.Union or (origin is not None and type(None) in args):  # Optional[T] / T | None
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null")):
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(value, inner[0], key)
    try:
        if tp is bool:
            if isinstance(value, str):
                low = value.lower()
                if low in ("true", "1", "yes", "on"):
                    return True
                if low in ("false", "0", "no", "off"):
                    return False
                raise ValueError
            if isinstance(value, (bool, int)) and value in (0, 1):
                return bool(value)
            raise ValueError
        if tp is int:
            if isinstance(value, bool):
                raise ValueError
            if isinstance(value, str):
                f = float(value)
                if f != int(f):
                    raise ValueError
                return int(f)
            if isinstance(value, float) and value != int(value):
                raise ValueError
            return int(value)
        if tp is float:
            if isinstance(value, bool):
                raise ValueError
            f = float(value)
            if not math.isfinite(f):
                raise ValueError(f"config key {key!r} expects a finite number, got {value!r}")
            return f
        if tp is str:
            if not isinstance(value, str):
                raise ValueError
            return value
        if origin is tuple:
            if isinstance(value, str):
                value = [v for v in value.replace("(", "").replace(")", "").split(",") if v.strip()]
            elem = args[0] if args else str
            return tuple(_coerce(v.strip() if isinstance(v, str) else v, elem, key) for v in value)
    except (TypeError, ValueError) as e:
        if "finite" in str(e):
            raise
        raise ValueError(f"config key {key!r} expects {getattr(tp, '__name__', tp)}, got {value!r}") from None
    return value


def apply_overrides(cfg, overrides: dict[str, Any], _prefix: str = ""):
    """New config with dotted-key overrides applied (values may be strings from a CLI)."""
    if not overrides:
        return cfg
    valid = flat_keys(cfg)
    unknown = sorted(k for k in overrides if k not in valid and not any(v.startswith(k + ".") for v in valid))
    if unknown:
        raise ValueError(f"unknown config key(s) {unknown}; valid keys: {valid}")
    types = _field_types(type(cfg))
    nested: dict[str, dict[str, Any]] = {}
    direct: dict[str, Any] = {}
    for key, value in overrides.items():
        head, _, rest = key.partition(".")
        sub = getattr(cfg, head)
        if rest:
            nested.setdefault(head, {})[rest] = value
        elif _is_config(sub):
            if not isinstance(value, dict):
                raise ValueError(f"config key {_prefix + head!r} is a section; give a mapping, got {value!r}")
            nested.setdefault(head, {}).update(flatten_mapping(value))
        else:
            direct[head] = _coerce(value, types[head], _prefix + head)
    for head, sub_over in nested.items():
        direct[head] = apply_overrides(getattr(cfg, head), sub_over, _prefix + head + ".")
    return dataclasses.replace(cfg, **direct)


def flatten_mapping(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"sac": {"actor_lr": 1e-4}} -> {"sac.actor_lr": 1e-4}."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten_mapping(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def read_yaml(path: str | Path):
    """A YAML file's content; a missing, unreadable or malformed file is a ValueError naming it
    (and the line of a syntax error)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{'file' if not path.exists() else 'not a file:'} {str(path)!r}"
                         f"{' does not exist' if not path.exists() else ''}")
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ValueError(f"{str(path)!r} is not valid YAML{where}: {getattr(e, 'problem', None) or e}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"cannot read {str(path)!r}: {e}") from None


def load_yaml(cfg, path: str | Path):
    """Apply a YAML file's (nested) mapping on top of `cfg`."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"config file {str(path)!r} does not exist")
    data = read_yaml(path) or {}
    if not isinstance(data, dict):
        raise ValueError(f"config file {str(path)!r} must hold a mapping, got {type(data).__name__}")
    try:
        return apply_overrides(cfg, flatten_mapping(data))
    except ValueError as e:
        raise ValueError(f"config file {str(path)!r}: {e}") from None


# The repo's config layers (configs/envs/<env>.yaml, configs/agents/<agent>.yaml), found from
# this file rather than the working directory, so the CLIs run from anywhere.
CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def env_layer(env: str) -> Path:
    """The env's config layer: configs/envs/<env>.yaml, or for a task of your own
    ("package.module:factory") train.yaml beside its module."""
    if ":" in env:
        import importlib

        return Path(importlib.import_module(env.partition(":")[0]).__file__).parent / "train.yaml"
    return CONFIGS / "envs" / f"{env}.yaml"


def resolve(overrides: dict[str, Any], files: tuple[str | Path, ...] = ()):
    """The one config story of train.py and sweep.py: `TrainConfig()`, then the env's
    (`env_layer`) and the agent's YAML layer (env and agent as `overrides` name them, else the
    defaults), then `files`, then `overrides` (dotted keys; strings from a command line or
    typed values)."""
    import envs
    from sacgmm_jax.refine.trainer import TrainConfig

    if not CONFIGS.is_dir():
        raise ValueError(f"config layers not found: {str(CONFIGS)!r} is not a directory")
    cfg = TrainConfig()
    env = overrides.get("env", cfg.env)
    agent = overrides.get("agent", cfg.agent)
    envs.base._lookup(env)   # a registered name, or "package.module:factory" (imported here)
    for path in (env_layer(env), CONFIGS / "agents" / f"{agent}.yaml"):
        if path.exists():  # a test env has no layer
            cfg = load_yaml(cfg, path)
    for path in files:
        cfg = load_yaml(cfg, path)
    return apply_overrides(cfg, overrides)
