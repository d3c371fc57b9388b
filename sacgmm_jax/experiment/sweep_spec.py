"""Sweep specs: which runs an ablation sweep holds, and which of them share one compile.

A spec (YAML in configs/sweeps/) names config keys to vary:

    name: table1                  # default: the file's stem
    table: table1                 # layout of results/<name>/table.md (see tables.py)
    base: {num_envs: 64}          # config keys for every run
    axes:                         # the runs are the cartesian product of the axes
      agent: [sacgmm, resgmm, sac, gmm]
      env: [peg, lever]
      seed: [0, 1, 2, 3, 4]
      model:                      # a *bundle*: any other name, whose values set keys together
        - {agent: sac, reward: dense, interactions: 61440}
        - {agent: sacgmm, reward: sparse}
    exclude:                      # drop the runs that match every key of an entry
      - {agent: gmm, sensor: true}

Each run's config is `config.resolve` of `base` and the run's axis values: the layers of train.py
(`TrainConfig()`, configs/envs/<env>.yaml, configs/agents/<agent>.yaml), then those keys. Keys in `settings.VMAPPED_KEYS`
(seed, noise, SAC hparams, delta scales) change only array values; every other key (env, agent,
sensor, window, skill.n_components, network sizes, ...) changes shapes or code. Runs whose
configs agree on every non-vmapped key form one *cell*: one compile, all its runs in one
`jax.vmap`.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
import re
import types
import typing
from pathlib import Path
from typing import Any

import yaml

from sacgmm_jax.experiment import config as config_lib
from sacgmm_jax.rl import sac
from sacgmm_jax.refine import trainer
from sacgmm_jax.refine.settings import DELTA_SCALES, VMAPPED_KEYS

TABLES = ("table1", "table2", "table3", "curve", "plain")
SPEC_KEYS = ("name", "table", "base", "axes", "exclude")


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A parsed, validated spec. axes: name -> values (scalars, or dicts of config keys for a
    bundle); base and exclude entries map dotted config keys to values."""

    name: str
    table: str
    base: dict[str, Any]
    axes: dict[str, tuple]
    exclude: tuple[dict[str, Any], ...] = ()

    @classmethod
    def load(cls, path: str | Path, overrides: dict[str, Any] | None = None) -> "SweepSpec":
        """Read a YAML spec; `overrides` (dotted keys, typed values) are added to its base."""
        path = Path(path)
        if not path.exists():
            raise ValueError(f"sweep spec {str(path)!r} does not exist")
        data = config_lib.read_yaml(path)
        if not isinstance(data, dict):
            raise ValueError(f"sweep spec {str(path)!r} must hold a mapping, got {type(data).__name__}")
        data.setdefault("name", path.stem)
        if overrides:
            data["base"] = {**config_lib.flatten_mapping(data.get("base") or {}), **overrides}
        try:
            spec = cls.from_dict(data)
            expand(spec)   # every run's config, checked here so that an error names the file
            return spec
        except ValueError as e:
            raise ValueError(f"sweep spec {str(path)!r}: {e}") from None

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "SweepSpec":
        unknown = sorted(set(data) - set(SPEC_KEYS))
        if unknown:
            raise ValueError(f"unknown sweep spec key(s) {unknown}; valid: {list(SPEC_KEYS)}")
        name = data.get("name")
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9._-]+", name):
            raise ValueError(f"sweep name must be a non-empty string of letters, digits, '.', '_', '-', got {name!r}")
        table = data.get("table", "plain")
        if table not in TABLES:
            raise ValueError(f"unknown table {table!r}; valid tables: {list(TABLES)}")
        base = data.get("base") or {}
        if not isinstance(base, dict):
            raise ValueError(f"sweep base must be a mapping of config keys, got {base!r}")
        base = config_lib.flatten_mapping(base)
        for key, value in base.items():
            _check_value(key, value, "base")
        axes_in = data.get("axes")
        if not isinstance(axes_in, dict) or not axes_in:
            raise ValueError(f"sweep spec needs 'axes': a non-empty mapping of axis name -> list of values, got {axes_in!r}")
        axes = {axis: _check_axis(axis, values) for axis, values in axes_in.items()}
        owner: dict[str, str] = {}
        for axis, values in axes.items():
            for key in _axis_keys(values) if _is_bundle(values) else [axis]:
                if key in owner and owner[key] != axis:
                    raise ValueError(f"config key {key!r} is set by two axes, {owner[key]!r} and {axis!r}")
                owner[key] = axis
        exclude = data.get("exclude") or []
        if not isinstance(exclude, list) or not all(isinstance(e, dict) and e for e in exclude):
            raise ValueError(f"exclude must be a list of non-empty mappings of config keys, got {exclude!r}")
        exclude = [config_lib.flatten_mapping(e) for e in exclude]
        for entry in exclude:
            for key, value in entry.items():
                _check_value(key, value, "exclude")
        return cls(name=name, table=table, base=base, axes=axes, exclude=tuple(exclude))

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "table": self.table, "base": dict(self.base),
                "axes": {k: [dict(v) if isinstance(v, dict) else v for v in vs] for k, vs in self.axes.items()},
                "exclude": [dict(e) for e in self.exclude]}


@dataclasses.dataclass(frozen=True)
class Run:
    """One training run: its name inside the cell, full config and its axis values."""

    name: str
    cfg: trainer.TrainConfig
    values: dict[str, Any]


@dataclasses.dataclass(frozen=True)
class Cell:
    """Runs that share one compiled program (they differ only in vmapped keys)."""

    name: str
    cfg: trainer.TrainConfig     # the first run's config: what the program is built from
    runs: tuple[Run, ...]


def _key_type(key: str):
    """The field type of a dotted TrainConfig key."""
    cls, tp = trainer.TrainConfig, None
    for part in key.split("."):
        tp = typing.get_type_hints(cls)[part]
        cls = tp
    return tp


def _valid_keys() -> list[str]:
    return config_lib.flat_keys(trainer.TrainConfig())


def _check_value(key: str, value: Any, where: str) -> None:
    """ValueError unless `value` has the YAML type of config key `key` (no string coercion)."""
    if key not in _valid_keys():
        raise ValueError(f"unknown config key {key!r} in {where}; valid keys: {_valid_keys()}")
    tp = _key_type(key)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        if value is None:
            return
        tp = next(a for a in typing.get_args(tp) if a is not type(None))
    ok = {
        bool: lambda v: isinstance(v, bool),
        int: lambda v: isinstance(v, int) and not isinstance(v, bool),
        float: lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
        str: lambda v: isinstance(v, str),
    }.get(tp)
    if ok is None:  # tuples (network sizes): a list of ints
        ok = lambda v: isinstance(v, (list, tuple)) and all(isinstance(x, int) and not isinstance(x, bool) for x in v)
    if not ok(value):
        name = getattr(tp, "__name__", str(tp))
        hint = ""
        if tp is float and isinstance(value, str):   # YAML 1.1 reads 3e-3 (no dot) as a string
            try:
                number = float(value)
            except ValueError:
                number = math.nan
            hint = f"; write it as {number!r}" if math.isfinite(number) else ""
        raise ValueError(f"{where}: config key {key!r} expects {name}, got {value!r} ({type(value).__name__}){hint}")


def _is_bundle(values: tuple) -> bool:
    return isinstance(values[0], dict)


def _axis_keys(values: tuple) -> list[str]:
    return list(dict.fromkeys(k for v in values for k in v))


def _check_axis(name: str, values: Any) -> tuple:
    if not isinstance(values, list):
        raise ValueError(f"axis {name!r} must be a list of values, got {values!r}")
    if not values:
        raise ValueError(f"axis {name!r} is empty; give it at least one value")
    bundles = [isinstance(v, dict) for v in values]
    if any(bundles) and not all(bundles):
        raise ValueError(f"axis {name!r} mixes mappings and plain values: {values!r}")
    if all(bundles):
        if name in _valid_keys():
            raise ValueError(f"axis {name!r} is a config key; its values must be plain values, got mappings")
        for v in values:
            if not v:
                raise ValueError(f"bundle axis {name!r} has an empty mapping")
            for key, value in config_lib.flatten_mapping(v).items():
                _check_value(key, value, f"axis {name!r}")
        values = [config_lib.flatten_mapping(v) for v in values]
    else:
        if name not in _valid_keys():
            raise ValueError(f"unknown axis {name!r}: an axis is a config key ({_valid_keys()}), "
                             "or a bundle whose values are mappings of config keys")
        for v in values:
            _check_value(name, v, f"axis {name!r}")
    seen = [yaml.safe_dump(v) for v in values]
    if len(set(seen)) != len(seen):
        raise ValueError(f"axis {name!r} repeats a value: {values!r}")
    return tuple(values)


def compiled_part(cfg: trainer.TrainConfig) -> trainer.TrainConfig:
    """`cfg` with every vmapped key at a fixed value: equal for runs that share a compile."""
    sac_default, delta_default = sac.SacConfig(), trainer.adapt.DeltaConfig()
    hp = {k: getattr(sac_default, k) for k in sac.HPARAM_NAMES}
    scales = {k: getattr(delta_default, k) for k in DELTA_SCALES}
    return dataclasses.replace(cfg, seed=0, noise=0.0, sac=dataclasses.replace(cfg.sac, **hp),
                               delta=dataclasses.replace(cfg.delta, **scales))


def _label(values: dict[str, Any], empty: str) -> str:
    """File-name-safe 'key-value__key-value' (`empty` when there are none)."""
    def text(v):
        return ("on" if v else "off") if isinstance(v, bool) else str(v)
    parts = [f"{k}-{text(v)}" for k, v in values.items()]
    return re.sub(r"[^A-Za-z0-9._=-]+", "_", "__".join(parts)) or empty


def expand(spec: SweepSpec) -> list[Cell]:
    """The spec's cells, in axis order, each with its runs."""
    names = list(spec.axes)
    runs: list[tuple[dict[str, Any], trainer.TrainConfig]] = []
    for combo in itertools.product(*(spec.axes[n] for n in names)):
        values: dict[str, Any] = {}
        for name, v in zip(names, combo):
            values.update(v if isinstance(v, dict) else {name: v})
        try:
            cfg = config_lib.resolve({**spec.base, **values})
        except ValueError as e:
            raise ValueError(f"run {values}: {e}") from None
        if not any(all(config_value(cfg, k) == _plain(v) for k, v in e.items()) for e in spec.exclude):
            runs.append((values, cfg))
    if not runs:
        raise ValueError(f"sweep {spec.name!r}: exclude leaves no runs")
    groups: dict[trainer.TrainConfig, list[tuple[dict, trainer.TrainConfig]]] = {}
    for values, cfg in runs:
        groups.setdefault(compiled_part(cfg), []).append((values, cfg))
    cells = []
    for members in groups.values():
        values0 = members[0][0]
        cell_name = _label({k: v for k, v in values0.items() if k not in VMAPPED_KEYS}, "all")
        cell_runs = tuple(Run(_label({k: v for k, v in vals.items() if k in VMAPPED_KEYS}, "run"), cfg, vals)
                          for vals, cfg in members)
        if len({r.name for r in cell_runs}) != len(cell_runs):
            raise ValueError(f"cell {cell_name!r} holds runs with the same settings: {[r.values for r in cell_runs]}")
        cells.append(Cell(cell_name, members[0][1], cell_runs))
    if len({c.name for c in cells}) != len(cells):
        raise ValueError(f"two cells have the same name: {[c.name for c in cells]}")
    return cells


def select(spec: SweepSpec, cells: list[Cell], only: dict[str, list]) -> list[Run]:
    """The runs of `cells` whose values match `only` (name -> allowed values; a run passes if, for
    every name, its value is one of those given). A name is a plain axis or a config key that a
    bundle axis sets (Table III's `agent`, inside its `model` bundle). Empty `only`: every run."""
    bundled = {k: axis for axis, vs in spec.axes.items() if _is_bundle(vs) for k in _axis_keys(vs)}
    for name, values in only.items():
        if name in spec.axes and _is_bundle(spec.axes[name]):
            raise ValueError(f"--only cannot select on bundle axis {name!r}; select on a key it sets: "
                             f"{_axis_keys(spec.axes[name])}")
        if name in spec.axes:
            allowed = list(spec.axes[name])
        elif name in bundled:
            allowed = list(dict.fromkeys(v[name] for v in spec.axes[bundled[name]] if name in v))
        else:
            raise ValueError(f"--only names {name!r}, not an axis of sweep {spec.name!r} nor a key one of "
                             f"its bundles sets; its axes: {list(spec.axes)}, bundled keys: {list(bundled)}")
        missing = [v for v in values if v not in allowed]
        if missing or not values:
            raise ValueError(f"--only {name}: value(s) {missing or values} not on the axis; its values: {allowed}")

    def value(run: Run, name: str) -> Any:
        return run.values[name] if name in spec.axes else config_value(run.cfg, name)

    picked = [r for c in cells for r in c.runs if all(value(r, n) in vs for n, vs in only.items())]
    if not picked:
        raise ValueError(f"--only {only} matches no run of sweep {spec.name!r}")
    return picked


def config_value(cfg, key: str) -> Any:
    """The value of a dotted key ("sac.actor_lr") in a config."""
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


def _plain(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v
