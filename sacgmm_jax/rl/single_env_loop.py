"""Off-policy training loop for one functional env: act, step, store, update, auto-reset.

Works with any env object that has `reset(key) -> S`, `step(S, action) -> S` (S with `obs`,
`reward`, `terminated`, `truncated`), `observation_spec()`, `action_size` and
`episode_steps`, e.g. `envs.pendulum.Pendulum`. Everything is pure, so
`jit(vmap(partial(init, env=..., ...)))` over seeds (and hparams) trains several agents,
each with its own buffer, in one program; a host loop over `run` chunks gives progress.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from sacgmm_jax.rl import replay, sac


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """buffer_capacity: replay slots; random_steps: uniform-random warm-up steps before learning
    (a `run(..., learn=False)` chunk); updates_per_step: gradient steps per env step."""

    buffer_capacity: int = 100_000
    random_steps: int = 1000
    updates_per_step: int = 1

    def __post_init__(self):
        if self.buffer_capacity < 1:
            raise ValueError(f"buffer_capacity must be >= 1, got {self.buffer_capacity}")
        if self.random_steps < 0:
            raise ValueError(f"random_steps must be >= 0, got {self.random_steps}")
        if self.updates_per_step < 1:
            raise ValueError(f"updates_per_step must be >= 1, got {self.updates_per_step}")


@struct.dataclass
class LoopState:
    """agent, its buffer, the env state, the running return () of the current episode, a key."""

    agent: sac.SacState
    buffer: replay.ReplayBuffer
    env_state: Any
    episode_return: jax.Array
    key: jax.Array


def init(
    key: jax.Array,
    env: Any,
    sac_config: sac.SacConfig,
    loop_config: LoopConfig,
    hparams: sac.SacHparams | None = None,
) -> LoopState:
    """Fresh agent, empty buffer, reset env."""
    k_agent, k_env, k_loop = jax.random.split(key, 3)
    obs_spec = env.observation_spec()
    agent = sac.init(k_agent, sac_config, obs_spec, env.action_size, hparams)
    buffer = replay.init(loop_config.buffer_capacity, replay.transition_spec(obs_spec, env.action_size))
    return LoopState(agent, buffer, env.reset(k_env), jnp.zeros(()), k_loop)


def run(
    state: LoopState, env: Any, loop_config: LoopConfig, n_steps: int, learn: bool = True
) -> tuple[LoopState, dict[str, jax.Array]]:
    """`n_steps` env steps. learn=False: uniform random actions and no updates (warm-up).

    Returns the new state and per-step logs (n_steps,): "episode_return" (the finished
    episode's return at its last step, NaN elsewhere) and, when learning, SAC metrics.
    Stored next_obs is the true final observation; the env resets after storing it.
    """

    def body(ls: LoopState, _):
        key, k_act, k_reset, k_update = jax.random.split(ls.key, 4)
        obs = ls.env_state.obs
        if learn:
            action = sac.act(ls.agent, obs, k_act)
        else:
            action = jax.random.uniform(k_act, (env.action_size,), minval=-1.0, maxval=1.0)
        nxt = env.step(ls.env_state, action)
        item = replay.Transition(obs, action, nxt.reward, nxt.obs, nxt.terminated, nxt.truncated)
        buffer = replay.add(ls.buffer, jax.tree.map(lambda x: x[None], item))
        done = nxt.terminated | nxt.truncated
        ret = ls.episode_return + nxt.reward
        env_state = jax.tree.map(lambda r, n: jnp.where(done, r, n), env.reset(k_reset), nxt)
        agent, metrics = ls.agent, {}
        if learn:
            agent, metrics = sac.update_from_buffer(agent, buffer, k_update, loop_config.updates_per_step)
        log = {"episode_return": jnp.where(done, ret, jnp.nan), **metrics}
        return LoopState(agent, buffer, env_state, jnp.where(done, 0.0, ret), key), log

    return jax.lax.scan(body, state, None, length=int(n_steps))


def evaluate(agent: sac.SacState, env: Any, key: jax.Array, n_episodes: int) -> jax.Array:
    """Returns (n_episodes,) of the deterministic (tanh-mean) policy over full episodes."""

    def episode(k):
        def body(carry, _):
            s, ret, alive = carry
            nxt = env.step(s, sac.act(agent, s.obs, k, deterministic=True))
            ret = ret + jnp.where(alive, nxt.reward, 0.0)
            return (nxt, ret, alive & ~(nxt.terminated | nxt.truncated)), None

        init_carry = (env.reset(k), jnp.zeros(()), jnp.ones((), bool))
        (_, ret, _), _ = jax.lax.scan(body, init_carry, None, length=env.episode_steps)
        return ret

    return jax.vmap(episode)(jax.random.split(key, int(n_episodes)))
