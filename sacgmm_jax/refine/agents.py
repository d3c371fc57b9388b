"""The four skill models of the paper, as one decision step over a batched env.

- `gmm`:    the fitted skill alone (no learning).
- `sac`:    SAC outputs the end-effector velocity at every control step.
- `resgmm`: SAC adds a residual velocity to the skill's at every control step.
- `sacgmm`: every `window` control steps SAC outputs a change of the skill's mixture
            (priors, means, covariances), which drives the next `window` steps.

A *decision* is one SAC action and the env steps it drives (1, or `window` for sacgmm); it is
what the replay buffer stores and what the interaction budget counts.
"""
from __future__ import annotations

import dataclasses
import jax
import jax.numpy as jnp

from envs.base import MjxEnv, State, select
from sacgmm_jax.refine import adapt, skill_fit as skill_lib

AGENTS = ("sacgmm", "resgmm", "sac", "gmm")


@dataclasses.dataclass(frozen=True)
class AgentSpec:
    """Static description of how an agent acts on an env."""

    name: str
    window: int                       # env steps per decision
    action_dim: int                   # SAC action size (0 for gmm)
    delta: adapt.DeltaConfig
    residual_scale: float             # resgmm: residual = scale * max_speed * action

    @property
    def learns(self) -> bool:
        return self.name != "gmm"


def make_spec(name: str, window: int, delta: adapt.DeltaConfig, residual_scale: float,
              n_components: int, dim: int = 3) -> AgentSpec:
    if name not in AGENTS:
        raise ValueError(f"unknown agent {name!r}; valid agents: {list(AGENTS)}")
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    if name == "sacgmm":
        return AgentSpec(name, window, adapt.action_dim(n_components, 2 * dim, delta), delta, residual_scale)
    if name == "gmm":
        return AgentSpec(name, window, 0, delta, residual_scale)
    return AgentSpec(name, 1, dim, delta, residual_scale)


def sac_obs(env: MjxEnv, state: State, with_image: bool, time_aware: bool = False) -> dict[str, jax.Array]:
    """What SAC sees: the pose relative to the observed target (as the original code), with
    `time_aware` the fraction of the episode left, and the sensor image. Not the pose or the
    observed target themselves: their placement prior would reveal part of the observation
    error (an observed target near the edge of the placement range is likely off inwards), and
    the envs start the robot relative to the observed target, so at reset this state holds
    nothing about the error (tests/test_noise_leak.py); only the sensor can tell."""
    pose = state.obs["pose"]
    parts = [pose - state.obs["target"]]
    if time_aware:
        left = 1.0 - state.info["step"].astype(jnp.float32) / env.config.episode_steps
        parts.append(left[None])
    obs = {"state": jnp.concatenate(parts)}
    if with_image:
        obs["image"] = env.sensor_image(state)
    return obs


ERROR_LABEL_DIM = 3


def target_error(state: State) -> jax.Array:
    """(3,) the observed target's error, obs["target"] - info["target_true"] (the env API's keys;
    cm, so that 1 cm of noise is a label of order 1): what only a simulator knows, the label of
    `SacConfig.error_prediction`. It teaches the image latent to show the error; the actor and
    critic never see it (trainer.py stores it beside the transition, outside the obs)."""
    return 100.0 * (state.obs["target"] - state.info["target_true"])


def decision(env: MjxEnv, spec: AgentSpec, skill: skill_lib.Skill, base_cond, state: State,
             action: jax.Array, scales=None, base: bool | jax.Array = False) -> tuple[State, dict[str, jax.Array]]:
    """Run one decision of one env. action: (spec.action_dim,) in [-1, 1] (ignored by gmm).

    scales: optional traced (prior, mean, cov, attractor) delta scales for sacgmm (see `adapt.apply_delta`).
    base: run the base skill instead of the agent (a bool or a traced flag): the GMM's velocity for
    every agent, so a `sac` run's baseline is the skill too, not a robot standing still.
    Steps stop counting once the episode ends inside a window; the state is frozen there.
    Returns the state after the decision and {reward (summed), steps, success}.
    """
    max_speed = env.config.max_speed
    if spec.name == "sacgmm":
        cond = skill_lib.condition(adapt.apply_delta(skill.gmm, action, spec.delta, scales))
    else:
        cond = base_cond

    def velocity(s: State) -> jax.Array:
        if spec.name == "sac":
            v = max_speed * action
        else:
            v = skill_lib.velocity(cond, skill, s.obs["pose"], s.obs["target"])
            if spec.name == "resgmm":
                v = v + spec.residual_scale * max_speed * action
        if base is not False:
            v = jnp.where(base, skill_lib.velocity(base_cond, skill, s.obs["pose"], s.obs["target"]), v)
        return v

    def body(carry, _):
        s, reward, steps, success, done = carry
        s2 = env.step(s, velocity(s))
        live = ~done
        reward = reward + jnp.where(live, s2.reward, 0.0)
        steps = steps + live.astype(jnp.int32)
        success = success | (live & (s2.metrics["success"] > 0.5))
        return (select(done, s, s2), reward, steps, success, done | s2.done), None

    init = (state, jnp.zeros(()), jnp.zeros((), jnp.int32), jnp.zeros((), bool), jnp.zeros((), bool))
    (state, reward, steps, success, _), _ = jax.lax.scan(body, init, None, length=spec.window)
    return state, {"reward": reward, "steps": steps, "success": success}

