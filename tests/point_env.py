"""A point-mass reaching task with the env interface of peg / lever / door and no physics.

It compiles in seconds where an MJX scene takes minutes on a 2-core CPU, so the sweep tests
can compile several programs. `registered()` makes it env "point" for the duration of a block
(not at import: other tests check the list of env names).
"""
from __future__ import annotations

import contextlib
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.base import EnvConfig, State, replace_config
from sacgmm_jax.skill import gmm as gmm_lib
from sacgmm_jax.refine import skill_fit as skill_lib


@dataclasses.dataclass(frozen=True)
class PointConfig(EnvConfig):
    success_radius: float = 0.01   # success once the point is this close to the true target (m)
    start_height: float = 0.03     # the point starts this far above the target


class PointEnv:
    """State.data is {"pos": (3,)}; the sensor image is a blob centred on the true offset."""

    image_channels = 1
    action_size = 3

    def __init__(self, config: PointConfig | None = None, **overrides):
        self.config = replace_config(config or PointConfig(), **overrides)

    def sensor_image(self, state: State) -> jax.Array:
        s = self.config.image_size
        if not self.config.sensor:
            return jnp.zeros((1, s, s), jnp.float32)
        offset = state.data["pos"][:2] - state.info["target_true"][:2]
        grid = jnp.linspace(-0.05, 0.05, s)
        blob = jnp.exp(-((grid[None, :] - offset[0]) ** 2 + (grid[:, None] - offset[1]) ** 2) / 2e-4)
        return blob[None].astype(jnp.float32)

    def _state(self, pos, target, observed, step, key, reward, success):
        truncated = (step >= self.config.episode_steps) & ~success
        state = State(
            data={"pos": pos},
            obs={"pose": pos, "target": observed, "image": jnp.zeros((1,) + (self.config.image_size,) * 2)},
            reward=reward, terminated=success, truncated=truncated,
            metrics={"success": success.astype(jnp.float32), "distance": jnp.linalg.norm(pos - target)},
            info={"target_true": target, "target_obs": observed, "step": step}, key=key,
        )
        return state.replace(obs={**state.obs, "image": self.sensor_image(state)})

    def reset(self, key: jax.Array, target_noise: jax.Array | None = None) -> State:
        sigma = self.config.target_noise if target_noise is None else target_noise
        k_target, k_start, k_noise, k_env = jax.random.split(key, 4)
        target = jax.random.uniform(k_target, (3,), minval=-0.05, maxval=0.05)
        pos = target + jnp.array([0.0, 0.0, self.config.start_height]) + jax.random.uniform(
            k_start, (3,), minval=-0.02, maxval=0.02)
        observed = target + sigma * jax.random.normal(k_noise, (3,))
        return self._state(pos, target, observed, jnp.int32(0), k_env, jnp.float32(0.0), jnp.array(False))

    def step(self, state: State, action: jax.Array) -> State:
        cfg = self.config
        target = state.info["target_true"]
        pos = state.data["pos"] + cfg.ctrl_dt * jnp.clip(action, -cfg.max_speed, cfg.max_speed)
        distance = jnp.linalg.norm(pos - target)
        success = distance < cfg.success_radius
        reward = jnp.where(success, cfg.success_reward, 0.0) if cfg.reward == "sparse" else -distance
        return self._state(pos, target, state.info["target_obs"], state.info["step"] + 1, state.key,
                           jnp.asarray(reward, jnp.float32), success)

    def expert_action(self, state: State, target: jax.Array) -> jax.Array:
        return jnp.clip(3.0 * (target - state.obs["pose"]), -self.config.max_speed, self.config.max_speed)


@contextlib.contextmanager
def registered():
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(envs.base._REGISTRY, "point", PointEnv)
        yield


def linear_skill(dim=3, k=3, rate=2.0) -> skill_lib.Skill:
    """A stable skill xdot = -rate x as a joint (x, xdot) mixture (no SEDS fit needed)."""
    rng = np.random.default_rng(0)
    a = -rate * np.eye(dim)
    means, covs = [], []
    for _ in range(k):
        mu = rng.normal(scale=0.05, size=dim)
        s = np.diag(rng.uniform(0.01, 0.03, size=dim) ** 2)
        means.append(np.concatenate([mu, a @ mu]))
        covs.append(np.block([[s, s @ a.T], [a @ s, a @ s @ a.T + 1e-6 * np.eye(dim)]]))
    g = gmm_lib.from_arrays(np.full(k, 1.0 / k), np.stack(means), np.stack(covs))
    return skill_lib.Skill(gmm=g, goal_offset=jnp.zeros(dim))
