"""A refined skill as a controller for a robot's loop: one control step at a time, no env.

`Policy` is a frozen pytree of what the skill needs at control time: the fitted skill (and its
base GMR conditioning), the SAC actor's and image encoder's parameters, the state
standardisation, and the static numbers of the run (agent, window N, max speed, clock).
`step(policy, window_state, pose, target, image)` is one control step: when the window counter
is 0 it builds SAC's observation as the trainer does (`agents.sac_obs`: the pose relative to
the observed target, the fraction of the episode left if the state is time-aware, the image),
takes SAC's deterministic action (tanh of the actor's mean) and adapts the mixture
(`adapt.apply_delta`); every step it returns the GMR velocity of the window's mixture, clipped
to the env's speed limit. `base_step` is the fitted skill alone, for comparison.

Everything is pure: jit `step` once and call it in the loop, or `vmap` it over robots
(`initial_state(policy, shape=(n,))`, `in_axes=(None, 0, 0, 0, 0)`). The velocities equal
those the trainer's deterministic evaluation commands for the same observations
(tests/test_policy.py). Loading a trained run: `sacgmm_jax.experiment.deploy.load_policy`.

    policy = deploy.load_policy("runs/lever")
    ws = policy_lib.initial_state(policy)          # at the start of every episode
    step = jax.jit(policy_lib.step)
    while running:
        v, ws = step(policy, ws, pose, target, image)   # v: (3,) m/s, |v_i| <= max_speed
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from sacgmm_jax.refine import adapt, agents, skill_fit as skill_lib
from sacgmm_jax.rl import sac
from sacgmm_jax.skill import gmr


@struct.dataclass
class Policy:
    """What a refined skill needs at control time.

    skill:       the fitted skill (joint (x, xdot) mixture over R^2d, goal offset (d,)).
    base_cond:   the base mixture's xdot | x conditioning (computed once).
    actor:       flax params of SAC's Gaussian actor; None for agent gmm.
    encoder:     flax params of the image encoder; None without a sensor (or for gmm).
    state_scale: (mean (S,), std (S,)) that standardise SAC's state vector; None: raw state.
    agent:       "sacgmm" | "resgmm" | "sac" | "gmm" (agents.AGENTS).
    window:      control steps per SAC decision (N; 1 for resgmm and sac).
    max_speed:   |velocity| limit per axis (m/s), as the env clips its action.
    time_aware:  SAC's state ends with the fraction of the episode left.
    episode_steps: the episode length that fraction is of (the env's).
    delta:       how a SAC action changes the mixture (sacgmm).
    residual_scale: resgmm's residual = scale * max_speed * action.
    sac_config:  SAC's network sizes (None for gmm); action_dim, image_shape (C, H, W) or None.
    """

    skill: skill_lib.Skill
    base_cond: gmr.Conditional
    actor: dict | None
    encoder: dict | None
    state_scale: tuple[jax.Array, jax.Array] | None
    agent: str = struct.field(pytree_node=False)
    window: int = struct.field(pytree_node=False)
    max_speed: float = struct.field(pytree_node=False)
    time_aware: bool = struct.field(pytree_node=False)
    episode_steps: int = struct.field(pytree_node=False)
    delta: adapt.DeltaConfig = struct.field(pytree_node=False)
    residual_scale: float = struct.field(pytree_node=False)
    sac_config: sac.SacConfig | None = struct.field(pytree_node=False)
    action_dim: int = struct.field(pytree_node=False)
    image_shape: tuple[int, int, int] | None = struct.field(pytree_node=False)

    @property
    def dim(self) -> int:
        """Pose dimension d (3)."""
        return self.skill.dim

    @property
    def state_dim(self) -> int:
        """Length S of SAC's state vector: d (pose - target) [+ 1 (time left)]."""
        return self.dim + int(self.time_aware)

    @property
    def learns(self) -> bool:
        return self.agent != "gmm"


@struct.dataclass
class WindowState:
    """What one robot's policy carries between control steps (leading axes for a batch).

    cond:    the mixture's xdot | x conditioning driving the current window.
    action:  (A,) SAC's action of the current window (resgmm and sac read it; A = 0 for gmm).
    counter: () int32 steps taken in the window; 0: the next step decides.
    step:    () int32 steps since the episode began (the clock of a time-aware state).
    """

    cond: gmr.Conditional
    action: jax.Array
    counter: jax.Array
    step: jax.Array


def make(skill: skill_lib.Skill, agent_state: sac.SacState | None, *, agent: str, window: int, max_speed: float,
         time_aware: bool, episode_steps: int, delta: adapt.DeltaConfig = adapt.DeltaConfig(),
         residual_scale: float = 0.3) -> Policy:
    """A Policy from a fitted skill and a SAC agent's state (None for agent gmm).

    Takes the actor and encoder parameters and the standardisation `sac.state_scale` of the
    agent's running statistics; nothing of the critic, the decoder, the optimisers or replay."""
    spec = agents.make_spec(agent, window, delta, residual_scale, skill.gmm.n_components, skill.dim)
    if not 0 < max_speed < float("inf"):
        raise ValueError(f"max_speed must be a positive number, got {max_speed}")
    if episode_steps < 1:
        raise ValueError(f"episode_steps must be >= 1, got {episode_steps}")
    base_cond = skill_lib.condition(skill.gmm)
    if not spec.learns:
        return Policy(skill, base_cond, None, None, None, agent, spec.window, float(max_speed), bool(time_aware),
                      int(episode_steps), delta, float(residual_scale), None, 0, None)
    if agent_state is None:
        raise ValueError(f"agent {agent!r} needs its SAC agent's state, got None")
    state_dim = skill.dim + int(time_aware)
    if agent_state.action_dim != spec.action_dim or agent_state.state_dim != state_dim:
        raise ValueError(f"the SAC agent has action size {agent_state.action_dim} and state size "
                         f"{agent_state.state_dim}; agent {agent!r} with this skill and time_aware={time_aware} "
                         f"needs {spec.action_dim} and {state_dim}")
    return Policy(
        skill=skill, base_cond=base_cond, actor=agent_state.params["actor"],
        encoder=agent_state.params.get("encoder"), state_scale=sac.state_scale(agent_state),
        agent=agent, window=spec.window, max_speed=float(max_speed), time_aware=bool(time_aware),
        episode_steps=int(episode_steps), delta=delta, residual_scale=float(residual_scale),
        sac_config=agent_state.config, action_dim=agent_state.action_dim, image_shape=agent_state.image_shape,
    )


def from_program(program, agent_state: sac.SacState | None) -> Policy:
    """The Policy of a built `trainer.Program` (its config, env and skill) with an agent's state."""
    cfg, env = program.cfg, program.env
    return make(program.skill, agent_state if program.spec.learns else None, agent=cfg.agent, window=cfg.window,
                max_speed=env.config.max_speed, time_aware=cfg.time_aware,
                episode_steps=env.config.episode_steps, delta=cfg.delta, residual_scale=cfg.residual_scale)


def initial_state(policy: Policy, shape: tuple[int, ...] = ()) -> WindowState:
    """The window state at the start of an episode (for `shape` robots): the base mixture, no
    action, counter 0 (the first step decides), clock 0."""
    ws = WindowState(cond=policy.base_cond, action=jnp.zeros((policy.action_dim,), jnp.float32),
                     counter=jnp.zeros((), jnp.int32), step=jnp.zeros((), jnp.int32))
    return jax.tree.map(lambda x: jnp.broadcast_to(x, shape + x.shape), ws)


def observation(policy: Policy, pose: jax.Array, target: jax.Array, step: jax.Array,
                image: jax.Array | None = None) -> dict[str, jax.Array]:
    """SAC's observation, as `agents.sac_obs` builds it from an env state: {"state": (S,) pose
    (d,) - target (d,) [, 1 - step / episode_steps], "image": (C, H, W) in [0, 1] with a sensor}."""
    parts = [pose - target]
    if policy.time_aware:
        left = 1.0 - jnp.asarray(step).astype(jnp.float32) / policy.episode_steps
        parts.append(left[None])
    obs = {"state": jnp.concatenate(parts)}
    if policy.image_shape is not None:
        if image is None:
            raise ValueError(f"this policy reads a sensor image of shape {policy.image_shape}; got None")
        if tuple(image.shape) != policy.image_shape:
            raise ValueError(f"image must have shape {policy.image_shape}, got {tuple(image.shape)}")
        obs["image"] = image
    return obs


def action(policy: Policy, obs: dict[str, jax.Array]) -> jax.Array:
    """SAC's deterministic action (A,) in [-1, 1] for one observation: tanh of the actor's mean
    on the standardised state and the image latent (`sac.act(..., deterministic=True)`)."""
    nets = sac.make_networks(policy.sac_config, policy.action_dim, policy.image_shape, policy.state_dim)
    features = sac.features(nets, policy.encoder, obs, policy.state_scale)
    mean, _ = nets.actor.apply(policy.actor, features)
    return jnp.tanh(mean)


def decide(policy: Policy, pose: jax.Array, target: jax.Array, step: jax.Array,
           image: jax.Array | None = None) -> tuple[gmr.Conditional, jax.Array]:
    """One SAC decision: (the conditioning of the window's mixture, the action (A,)). sacgmm
    adapts the base mixture by the action; resgmm and sac keep it and use the action directly."""
    a = action(policy, observation(policy, pose, target, step, image))
    if policy.agent == "sacgmm":
        return skill_lib.condition(adapt.apply_delta(policy.skill.gmm, a, policy.delta)), a
    return policy.base_cond, a


def _clip(policy: Policy, v: jax.Array) -> jax.Array:
    # as the lever and door envs clip their action (a non-finite velocity becomes 0)
    return jnp.clip(jnp.nan_to_num(v), -policy.max_speed, policy.max_speed)


def velocity(policy: Policy, cond: gmr.Conditional, a: jax.Array, pose: jax.Array, target: jax.Array) -> jax.Array:
    """The commanded velocity (d,) at `pose` for an observed `target` under the window's
    mixture `cond` and action `a`, as `agents.decision` computes it, clipped to max_speed."""
    if policy.agent == "sac":
        v = policy.max_speed * a
    else:
        v = skill_lib.velocity(cond, policy.skill, pose, target)
        if policy.agent == "resgmm":
            v = v + policy.residual_scale * policy.max_speed * a
    return _clip(policy, v)


def _advance(policy: Policy, ws: WindowState, cond, a) -> WindowState:
    return WindowState(cond=cond, action=a, counter=(ws.counter + 1) % policy.window, step=ws.step + 1)


def _check(policy: Policy, pose, target) -> None:
    for name, x in (("pose", pose), ("target", target)):
        if tuple(jnp.shape(x)) != (policy.dim,):
            raise ValueError(f"{name} must have shape ({policy.dim},), got {tuple(jnp.shape(x))}")


def step(policy: Policy, window_state: WindowState, pose: jax.Array, target: jax.Array,
         image: jax.Array | None = None) -> tuple[jax.Array, WindowState]:
    """One control step of one robot: (velocity (d,) in m/s, the next window state).

    pose (d,): the robot's pose (the env's obs["pose"]); target (d,): the observed target;
    image (C, H, W) in [0, 1]: the sensor image now, read only on the step that decides (counter
    0; pass any array of that shape otherwise), and None for a policy without a sensor. The
    decision runs under `lax.cond`, so an unbatched call pays for SAC only every N steps."""
    if not policy.learns:
        return base_step(policy, window_state, pose, target, image)
    _check(policy, pose, target)
    pose, target = jnp.asarray(pose, jnp.float32), jnp.asarray(target, jnp.float32)
    ws = window_state

    def decision():
        return decide(policy, pose, target, ws.step, image)

    if policy.window == 1:   # resgmm, sac: every step decides
        cond, a = decision()
    else:
        cond, a = jax.lax.cond(ws.counter == 0, decision, lambda: (ws.cond, ws.action))
    return velocity(policy, cond, a, pose, target), _advance(policy, ws, cond, a)


def base_step(policy: Policy, window_state: WindowState, pose: jax.Array, target: jax.Array,
              image: jax.Array | None = None) -> tuple[jax.Array, WindowState]:
    """One control step of the fitted skill alone (the trainer's base-GMM evaluation): the base
    mixture's GMR velocity (d,), clipped; `step`'s signature, the image ignored. The window
    state's counter and clock advance; its mixture and action stay as they are."""
    del image
    _check(policy, pose, target)
    pose, target = jnp.asarray(pose, jnp.float32), jnp.asarray(target, jnp.float32)
    v = _clip(policy, skill_lib.velocity(policy.base_cond, policy.skill, pose, target))
    ws = window_state
    return v, _advance(policy, ws, ws.cond, ws.action)
