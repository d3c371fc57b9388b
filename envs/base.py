"""Functional MJX environment interface shared by the peg, lever and door tasks.

In the style of mujoco_playground: an env object holds only static things (the compiled
model, config, ids); `reset(key) -> State` and `step(state, action) -> State` are pure, so
they batch with `vmap` and run inside `jit` / `lax.scan`.
"""
from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path
from typing import Any, Callable, ClassVar
from xml.etree import ElementTree

import jax
import jax.numpy as jnp
import mujoco
from flax import struct
from mujoco import mjx

ASSETS = Path(__file__).parent / "assets"


@struct.dataclass
class State:
    """One environment's state. Batched states come from `vmap(env.reset)`.

    data:       mjx.Data of the simulation.
    obs:        dict with "pose" (3,) gripper position, "target" (3,) *observed* target
                (true target + per-episode noise), "image" (C, H, W) float32 in [0, 1]
                (all zeros when the sensor is off).
    reward:     () float32 reward of the last step.
    terminated: () bool, success or failure (no bootstrapping).
    truncated:  () bool, time limit reached (bootstrap).
    metrics:    dict of () float32, the same keys after reset and step.
    info:       dict of env-private arrays (true target, step count, ...). Never observed.
    key:        the env's own PRNG key.
    """

    data: mjx.Data
    obs: dict[str, jax.Array]
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    metrics: dict[str, jax.Array]
    info: dict[str, Any]
    key: jax.Array

    @property
    def done(self) -> jax.Array:
        return self.terminated | self.truncated


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Settings common to every task. Tasks subclass this with their own fields."""

    ctrl_dt: float = 1.0 / 30.0     # control period (s)
    sim_dt: float = 1.0 / 240.0     # physics step (s)
    episode_steps: int = 300        # control steps before truncation
    max_speed: float = 0.15         # |commanded velocity| limit per axis (m/s)
    target_noise: float = 0.01      # std of the observed-target noise per axis (m), once per episode
    sensor: bool = True             # False: image is all zeros (the "no tactile / no depth" ablation)
    image_size: int = 64
    reward: str = "sparse"          # "sparse" | "dense"
    success_reward: float = 1.0

    @property
    def n_substeps(self) -> int:
        return max(1, round(self.ctrl_dt / self.sim_dt))

    def validate(self) -> None:
        if self.reward not in ("sparse", "dense"):
            raise ValueError(f"reward must be 'sparse' or 'dense', got {self.reward!r}")
        if self.target_noise < 0:
            raise ValueError(f"target_noise must be >= 0, got {self.target_noise}")
        if self.image_size < 8:
            raise ValueError(f"image_size must be >= 8, got {self.image_size}")
        if self.episode_steps < 1:
            raise ValueError(f"episode_steps must be >= 1, got {self.episode_steps}")


def replace_config(config: EnvConfig, **overrides) -> EnvConfig:
    """`dataclasses.replace` that names unknown keys and the valid ones."""
    valid = {f.name for f in dataclasses.fields(config)}
    unknown = sorted(set(overrides) - valid)
    if unknown:
        raise ValueError(
            f"unknown config key(s) {unknown} for {type(config).__name__}; valid keys: {sorted(valid)}"
        )
    new = dataclasses.replace(config, **overrides)
    new.validate()
    return new


class MjxEnv:
    """Base class: loads the MJCF, compiles it for MJX, and steps physics.

    Subclasses set `config_class`, `xml_name`, and implement `reset` and `step`.
    `image_channels` is the sensor image's channel count (2 tactile, 1 depth, 3 RGB).
    """

    config_class: ClassVar[type[EnvConfig]] = EnvConfig
    xml_name: ClassVar[str] = ""
    image_channels: ClassVar[int] = 1
    action_size: ClassVar[int] = 3

    def __init__(self, config: EnvConfig | None = None, **overrides):
        config = config or self.config_class()
        self.config = replace_config(config, **overrides)
        self.mj_model = self._load_model()
        self.mj_model.opt.timestep = self.config.sim_dt
        self.mjx_model = mjx.put_model(self.mj_model)

    def _load_model(self) -> mujoco.MjModel:
        return mujoco.MjModel.from_xml_path(str(ASSETS / self.xml_name))

    @property
    def dt(self) -> float:
        return self.config.ctrl_dt

    def reset(self, key: jax.Array, target_noise: jax.Array | None = None) -> State:
        """A fresh episode. target_noise overrides `config.target_noise` with a (traceable) std,
        so a sweep can vmap over the noise level; None keeps the config's value."""
        raise NotImplementedError

    def step(self, state: State, action: jax.Array) -> State:
        raise NotImplementedError

    def physics(self, data: mjx.Data, ctrl: jax.Array, model: mjx.Model | None = None) -> mjx.Data:
        """Hold `ctrl` for `n_substeps` physics steps (of `model`, default the env's own)."""
        data = data.replace(ctrl=ctrl)
        model = self.mjx_model if model is None else model

        def body(d, _):
            return mjx.step(model, d), None

        data, _ = jax.lax.scan(body, data, None, length=self.config.n_substeps)
        return data

    def observation_spec(self) -> dict[str, jax.ShapeDtypeStruct]:
        """Shapes and dtypes of `State.obs`, without running the env."""
        return jax.eval_shape(self.reset, jax.random.key(0)).obs


def is_unstable(data: mjx.Data) -> jax.Array:
    """True where the simulation blew up; such episodes end as failures."""
    return ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel)))


_REGISTRY: dict[str, Callable[..., MjxEnv]] = {}


def register(name: str, factory: Callable[..., MjxEnv]) -> None:
    _REGISTRY[name] = factory


def names() -> list[str]:
    return sorted(_REGISTRY)


def model_digest(name: str) -> str | None:
    """First 12 hex digits of the sha256 of env `name`'s MJCF in canonical form (comments and
    layout whitespace dropped); None for an env without one.

    Stored with a sweep's finished runs, so a run made on an edited scene is not taken for done."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown env {name!r}; valid envs: {names()}")
    xml = getattr(_REGISTRY[name], "xml_name", "")
    if not xml:
        return None
    canonical = ElementTree.canonicalize(from_file=str(ASSETS / xml), strip_text=True)
    return hashlib.sha256(canonical.encode()).hexdigest()[:12]


def make(name: str, config: EnvConfig | None = None, **overrides) -> MjxEnv:
    """`make("peg" | "lever" | "door", **overrides)`; unknown names list the valid ones."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown env {name!r}; valid envs: {names()}")
    return _REGISTRY[name](config, **overrides)
