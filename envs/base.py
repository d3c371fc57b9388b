"""Functional MJX environment interface shared by the peg, lever and door tasks, and your own.

In the style of mujoco_playground: an env object holds only static things (the compiled
model, config, ids); `reset(key) -> State` and `step(state, action) -> State` are pure, so
they batch with `vmap` and run inside `jit` / `lax.scan`.

Your own task (a worked one: `examples/button/`; the smallest, without physics:
`tests/point_env.py`). `train.py --env package.module:factory` (and `make`, sweep specs'
`env:`) imports `package.module` (from the repository root, where train.py runs) and calls
`factory(config=None, **overrides) -> env`: the env class itself, or a function that builds
one. `model_digest` reads `xml_name`, `assets` and `behaviour_version` off the factory (a class
has them; set them on a function) so a sweep reruns a run made on an edited scene, or on code
whose reset / step measure something else (raise `behaviour_version` for that). Subclassing
`MjxEnv` gives the MJCF loading (`assets / xml_name`), `physics` and `observation_spec`; any
object with the attributes below works. The trainer uses only these:

- `config_class` / `env.config`: a frozen dataclass subclassing `EnvConfig`, built with
  `replace_config` (unknown keys raise ValueError naming the valid ones). The trainer reads
  `ctrl_dt` (s per control step: demo velocities are pose differences / ctrl_dt, demo files are
  resampled to it), `episode_steps` (the time limit; the SAC state holds the fraction left),
  `max_speed` (m/s: the sac agent's action x max_speed is its velocity, the expert's velocity
  / max_speed its stored action), and passes `target_noise` (m, per-axis std of the
  observation error), `sensor` (False: the image is all zeros), `image_size` (H = W),
    reward` ("sparse" | "dense") and `episode_steps` from its own config as overrides, so an
  env's defaults for those five apply only when it is made directly; a task's own values for
  them (and any other config key) go in `train.yaml` beside its module, the config layer that
  `configs/envs/<env>.yaml` is for a built-in env;
  `camera_fovy` is passed only when set, and needs that field; `camera_mount` (the lever's)
  and `physics` ("jax" | "warp", in `EnvConfig`) likewise.
- `action_size = 3`: the action is the TCP's Cartesian velocity (m/s); the skill's pose is 3-D.
- `image_channels`: C of the sensor image (1 depth, 3 RGB, 2 or 6 tactile).
- `reset(key, target_noise=None) -> State`, pure in `key` (a jax.random key; all randomness
  from it). `target_noise` (None: `config.target_noise`) may be a traced () float (a sweep
  vmaps it): use it in arithmetic only. The noise is drawn once per episode; obs["target"]
  stays fixed until the next reset.
- `step(state, action) -> State`, pure; `action` (3,) float32 velocity, which the env clips to
  `max_speed` (GMR and SAC velocities are not clipped before). The trainer scans it and, once
  `done`, freezes the state (`jnp.where`) and resets, so what step does after done is unused.
- the `State` of both (`State` below), with one pytree structure, shape and dtype per leaf for
  reset and step (they meet in `lax.scan` carries and `jnp.where`): `obs` holds
  "pose" (3,) float32 TCP position, world frame; "target" (3,) float32 observed target (true
  target + the episode's noise); "image" (C, H, W) float32 in [0, 1] (step may carry the last
  one over; the trainer renders with `sensor_image`). `reward` () float32 (not weakly typed).
  `terminated` () bool: success or failure, no bootstrapping. `truncated` () bool:
  `info["step"] >= episode_steps` and not terminated. `metrics` dict of () float32, the same
  keys after reset and step, with "success" 1.0 on a step where the task is achieved (and
  terminated), else 0.0; the rest are logged only. `info` holds at least "target_true" (3,)
  the true target and "step" () int32 control steps since reset; never observed. `data` any
  pytree (the mjx.Data), `key` the env's own key.
- `sensor_image(state) -> (C, H, W)` float32 in [0, 1] of the current physics, all zeros when
  `config.sensor` is False; called by the trainer at every SAC decision (so, at a window of 32,
  once per 32 steps).
- `expert_action(state, target) -> (3,)` velocity (optional: needed only for the built-in
  scripted demos, `envs/expert_demos.py`, and the sac agent's demo episodes; not with `--demos
  FILE`). Given the *true* target it must reach metrics["success"] within episode_steps in most
  episodes; a demo ends at its first successful step, and the skill's attractor is the demos'
  mean final pose relative to the target, so a demo that crosses the success line with some
  speed puts the attractor a little past it.
- Optional: `mj_model` (keys the demo cache by the compiled scene; physics-free envs have
  none), `observation_spec`, `physics`, and the rendering hooks of `envs/render.py`.

The noise rule: nothing the agent sees but the image may reveal the observation error
obs["target"] - info["target_true"]. SAC's state is obs["pose"] - obs["target"] and the clock
(`sacgmm_jax/refine/agents.py:sac_obs`), so (1) start the robot relative to the *observed*
target (offset + jitter drawn independently of the noise), as a robot placed by its
perception would be; (2) place the true target at random in x, y and z: on an axis where it
never varies, the observed target (and obs["pose"] with it) gives the error outright; (3) check it with the
regression of `tests/test_noise_leak.py` (`tests/test_example_task.py` runs it on the button).
What physics tells through the episode (a tip stopped by a surface) is proprioception, not a leak.
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib
from pathlib import Path
from typing import Any, Callable, ClassVar
from xml.etree import ElementTree

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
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


REWARDS = ("sparse", "dense")
CAMERA_MOUNTS = ("world", "robot")   # the lever's depth camera: fixed in the world, or on the robot's base
PHYSICS = ("jax", "warp")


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
    physics: str = "jax"            # MJX implementation: "jax" | "warp" (NVIDIA's, needs warp-lang)
    # physics="warp": the most envs one vmapped call steps. MJX-Warp keeps one contact buffer for
    # all of them (this x the scene's contact slots); past it, contacts would be dropped.
    warp_worlds: int = 16384

    @property
    def n_substeps(self) -> int:
        return max(1, round(self.ctrl_dt / self.sim_dt))

    def validate(self) -> None:
        if self.physics not in PHYSICS:
            raise ValueError(f"physics must be one of {list(PHYSICS)}, got {self.physics!r}")
        if self.warp_worlds < 1:
            raise ValueError(f"warp_worlds must be >= 1, got {self.warp_worlds}")
        if self.reward not in REWARDS:
            raise ValueError(f"reward must be one of {list(REWARDS)}, got {self.reward!r}")
        if not self.target_noise >= 0:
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
    assets: ClassVar[Path] = ASSETS      # the folder of xml_name (a task outside envs/ keeps its own)
    # Raise it when reset / step change what a finished run measured with the MJCF unchanged
    # (placement, observations, success): model_digest folds it in, so a sweep reruns those runs.
    behaviour_version: ClassVar[int] = 0
    image_channels: ClassVar[int] = 1
    action_size: ClassVar[int] = 3

    def __init__(self, config: EnvConfig | None = None, **overrides):
        config = config or self.config_class()
        self.config = replace_config(config, **overrides)
        self.mj_model = self._load_model()
        self.mj_model.opt.timestep = self.config.sim_dt
        if self.config.physics == "warp":
            _require_warp()
            self._warp_contacts = max(1, self.contact_slots) * self.config.warp_worlds
            self.mjx_model = _quiet_solver_budget(mjx.put_model(self.mj_model, impl="warp"))
        else:
            self.mjx_model = mjx.put_model(self.mj_model)

    def _load_model(self) -> mujoco.MjModel:
        return mujoco.MjModel.from_xml_path(str(self.assets / self.xml_name))

    @property
    def dt(self) -> float:
        return self.config.ctrl_dt

    @property
    def contact_slots(self) -> int:
        """Contact slots per env that MJX's JAX implementation allocates (and solves) every step."""
        return int(mjx.make_data(mjx.put_model(self.mj_model))._impl.ncon)

    def make_data(self, model: mjx.Model | None = None) -> mjx.Data:
        """Fresh mjx.Data for `model` (default the env's own; a placed copy of it in lever / door).
        Warp builds its Data from the MjModel (the placement is in the model the step gets)."""
        if self.config.physics == "warp":
            return mjx.make_data(self.mj_model, impl="warp", naconmax=self._warp_contacts)
        return mjx.make_data(self.mjx_model if model is None else model)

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


def select(done: jax.Array, a, b):
    """`a` where `done` else `b`, for pytrees of env states (a scalar `done` per env under vmap).
    mjx.Data goes through `Data.where`, which keeps MJX-Warp's shared contact buffer whole."""
    def pick(x, y):
        return y.where(done, x) if isinstance(x, mjx.Data) else jnp.where(done, x, y)

    return jax.tree.map(pick, a, b, is_leaf=lambda x: isinstance(x, mjx.Data))


def take(tree, index):
    """`tree[index]` leaf by leaf for a pytree of batched env states (one env: an int index).
    mjx.Data goes through `Data[index]`, which leaves MJX-Warp's shared contact buffer whole."""
    return jax.tree.map(lambda x: x[index], tree, is_leaf=lambda x: isinstance(x, mjx.Data))


def _quiet_solver_budget(model: mjx.Model) -> mjx.Model:
    """Warp prints a line whenever the solver stops at `iterations` / `ls_iterations`; the scenes
    set small budgets on purpose (as the JAX implementation runs them, silently). Buffer
    overflows (contacts past `warp_worlds`, constraints) still warn."""
    from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType

    keep = int(OverflowType.ALL & ~(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS))
    return model.replace(opt=model.opt.replace(_impl=model.opt._impl.replace(warn_overflow=keep)))


def _require_warp() -> None:
    """physics="warp" needs NVIDIA's warp-lang (MJX ships its own copy of mujoco_warp)."""
    try:
        import warp  # noqa: F401
    except ImportError:
        raise ValueError("physics='warp' needs the warp-lang package (pip install 'sacgmm-jax[gpu]'); "
                         "physics='jax' needs nothing more") from None


def world_welded_geoms(mj_model: mujoco.MjModel, root: int) -> np.ndarray:
    """Ids of the geoms of body `root` and its descendants that are welded to the world."""
    body = mj_model.geom_bodyid
    return np.flatnonzero((mj_model.body_rootid[body] == root) & (mj_model.body_weldid[body] == 0))


def pose_geoms(data: mjx.Data, mj_model: mujoco.MjModel, geoms: np.ndarray) -> mjx.Data:
    """`data` with the world poses of `geoms` computed from their bodies' poses in `data`.

    MJX's Warp implementation poses the geoms of bodies welded to the world once, from the
    model, and then leaves them, so an object placed per episode through a batched `body_pos`
    (the handle tasks) would collide and render at the model's place. Its reset calls this after
    the forward pass, and Warp keeps the poses from then on; the JAX implementation computes the
    same values itself every step.
    """
    if len(geoms) == 0:
        return data
    body = mj_model.geom_bodyid[geoms]
    rot = np.zeros((len(geoms), 9))
    for i, g in enumerate(geoms):
        mujoco.mju_quat2Mat(rot[i], mj_model.geom_quat[g])
    xmat = data.xmat[body]
    pos = data.xpos[body] + jnp.einsum("gij,gj->gi", xmat, jnp.asarray(mj_model.geom_pos[geoms], xmat.dtype))
    mat = xmat @ jnp.asarray(rot.reshape(-1, 3, 3), xmat.dtype)
    return data.replace(geom_xpos=data.geom_xpos.at[geoms].set(pos), geom_xmat=data.geom_xmat.at[geoms].set(mat))


def is_unstable(data: mjx.Data) -> jax.Array:
    """True where the simulation blew up; such episodes end as failures."""
    return ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel)))


_REGISTRY: dict[str, Callable[..., MjxEnv]] = {}


def register(name: str, factory: Callable[..., MjxEnv]) -> None:
    _REGISTRY[name] = factory


def names() -> list[str]:
    return sorted(_REGISTRY)


def _lookup(name: str) -> Callable[..., MjxEnv]:
    """The factory of a registered name, or of "package.module:factory" (a task outside envs/,
    imported and registered under that name on first use)."""
    if name in _REGISTRY:
        return _REGISTRY[name]
    module, sep, attr = name.partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"unknown env {name!r}; valid envs: {names()}, or 'package.module:factory' "
                         "for a task of your own")
    try:
        factory = getattr(importlib.import_module(module), attr)
    except ImportError as e:
        raise ValueError(f"env {name!r}: cannot import module {module!r} ({e})") from None
    except AttributeError:
        raise ValueError(f"env {name!r}: module {module!r} has no {attr!r}") from None
    if not callable(factory):
        raise ValueError(f"env {name!r}: {module}.{attr} is not callable (an env class or factory)")
    register(name, factory)
    return factory


def model_digest(name: str) -> str | None:
    """First 12 hex digits of the sha256 of env `name`'s MJCF in canonical form (comments and
    layout whitespace dropped) and of its `behaviour_version` where that is not 0; None for an
    env without an MJCF.

    Stored with a sweep's finished runs, so a run made on an edited scene is not taken for done."""
    factory = _lookup(name)
    xml = getattr(factory, "xml_name", "")
    if not xml:
        return None
    canonical = ElementTree.canonicalize(from_file=str(getattr(factory, "assets", ASSETS) / xml), strip_text=True)
    version = getattr(factory, "behaviour_version", 0)
    if version:
        canonical += f"\nbehaviour_version={version}"
    return hashlib.sha256(canonical.encode()).hexdigest()[:12]


def make(name: str, config: EnvConfig | None = None, **overrides) -> MjxEnv:
    """`make("peg" | "lever" | "door" | "package.module:factory", **overrides)`; unknown names
    list the valid ones."""
    return _lookup(name)(config, **overrides)
