"""Gymnasium Pendulum-v1 in pure JAX: a small functional env for checking that SAC learns.

Same equations and constants as Gymnasium (g = 10, m = l = 1, dt = 0.05, max speed 8,
max torque 2, reward -(angle^2 + 0.1 thdot^2 + 0.001 u^2), start th ~ U[-pi, pi],
thdot ~ U[-1, 1], 200-step episodes that truncate). One difference of convention: the
action is normalised, a in [-1, 1], and the torque is u = max_torque * a, so the SAC
tanh output is used as is.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class PendulumState:
    """th, thdot: () angle (0 = upright) and angular velocity; t: () int32 steps taken.
    obs: {"state": (3,) (cos th, sin th, thdot)}; reward: () of the last step;
    terminated: () always False; truncated: () True at the time limit."""

    th: jax.Array
    thdot: jax.Array
    t: jax.Array
    obs: dict[str, jax.Array]
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array


def angle_normalize(x: jax.Array) -> jax.Array:
    """Wrap an angle to [-pi, pi)."""
    return (x + jnp.pi) % (2 * jnp.pi) - jnp.pi


@dataclasses.dataclass(frozen=True)
class Pendulum:
    """Pendulum-v1. `reset(key)` and `step(state, action)` are pure and vmappable."""

    max_speed: float = 8.0
    max_torque: float = 2.0
    dt: float = 0.05
    g: float = 10.0
    m: float = 1.0
    length: float = 1.0
    episode_steps: int = 200
    action_size: int = 1

    def _make(self, th, thdot, t, reward, truncated) -> PendulumState:
        obs = {"state": jnp.stack([jnp.cos(th), jnp.sin(th), thdot])}
        return PendulumState(th, thdot, t, obs, reward, jnp.zeros((), bool), truncated)

    def reset(self, key: jax.Array) -> PendulumState:
        k_th, k_thdot = jax.random.split(key)
        th = jax.random.uniform(k_th, (), minval=-jnp.pi, maxval=jnp.pi)
        thdot = jax.random.uniform(k_thdot, (), minval=-1.0, maxval=1.0)
        return self._make(th, thdot, jnp.zeros((), jnp.int32), jnp.zeros(()), jnp.zeros((), bool))

    def step(self, state: PendulumState, action: jax.Array) -> PendulumState:
        """action: (1,) in [-1, 1] (clipped), torque = max_torque * action."""
        if action.shape != (self.action_size,):
            raise ValueError(f"action must have shape ({self.action_size},), got {action.shape}")
        u = self.max_torque * jnp.clip(action[0], -1.0, 1.0)
        th, thdot = state.th, state.thdot
        cost = angle_normalize(th) ** 2 + 0.1 * thdot**2 + 0.001 * u**2
        new_thdot = thdot + (
            3.0 * self.g / (2.0 * self.length) * jnp.sin(th) + 3.0 / (self.m * self.length**2) * u
        ) * self.dt
        new_thdot = jnp.clip(new_thdot, -self.max_speed, self.max_speed)
        new_th = th + new_thdot * self.dt
        t = state.t + 1
        return self._make(new_th, new_thdot, t, -cost, t >= self.episode_steps)

    def observation_spec(self) -> dict[str, jax.ShapeDtypeStruct]:
        return jax.eval_shape(self.reset, jax.random.key(0)).obs
