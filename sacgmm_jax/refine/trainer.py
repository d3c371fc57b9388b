"""The compiled SAC-GMM training program: acting, env rollouts, replay and SAC updates.

One *iteration* is one decision of every env (SAC acts; for sacgmm the adapted GMM's GMR
velocity drives a `window`-step `lax.scan` of `env.step`), the transitions go into the replay
buffer, done envs reset, and `updates_per_iteration` gradient steps follow. A *chunk* is a
`lax.scan` of iterations, compiled once; the host loop (`experiment/run.py:train_loop`) only
moves chunks, for logging, evaluation and checkpoints. Everything is a pure function of a
`TrainState`, so a run is reproducible from its seed and a chunk can be vmapped over seeds.

Each piece (`init`, `iteration`, `chunk`, `evaluate`, `add_demos`) is a module-level function of
a `Setup` (config, env, agent, skill); `build` binds them to one and jits them into a `Program`.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
from flax import struct

from envs.base import CAMERA_MOUNTS, PHYSICS, REWARDS, MjxEnv, State, select
from sacgmm_jax.refine import adapt, agents, demo_file
from sacgmm_jax.rl import replay, sac
from sacgmm_jax.refine import skill_fit as skill_lib
from sacgmm_jax.skill import gmr
from sacgmm_jax.refine.settings import RunSettings


# The metrics of a warm-up chunk (no updates); a training chunk adds the SAC update's.
COLLECT_METRICS = ("train_reward", "episodes_done", "episodes_succeeded")


# Config keys that change how fast a run goes, not what it computes (tests/test_trainer.py checks
# the evaluation's batch), so a finished or resumed run may differ from the config in them.
SPEED_ONLY_KEYS = ("final_eval_batch",)

REPLAY_ROW_KEYS = ("interactions", "num_envs", "chunk_iterations", "agent", "demo_episodes", "episode_steps",
                   "buffer_capacity")


def replay_rows(interactions: int, num_envs: int, chunk_iterations: int, agent: str, demo_episodes: int,
                episode_steps: int, buffer_capacity: int) -> int:
    """The replay slots a run fills (TrainConfig.buffer_rows): two configs whose buffer_capacity
    differs but not this compute the same run."""
    per_chunk = num_envs * chunk_iterations
    stored = math.ceil(interactions / per_chunk) * per_chunk
    demo_rows = demo_episodes * episode_steps if agent == "sac" else 0
    return min(buffer_capacity, stored + demo_rows)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything a run needs. `interactions` counts decisions (transitions stored): env steps
    for sac / resgmm, `window`-step windows for sacgmm."""

    env: str = "lever"
    agent: str = "sacgmm"
    seed: int = 0
    num_envs: int = 64
    interactions: int = 4096
    window: int = 32
    updates_per_iteration: int = 16
    warmup: int = 256              # decisions collected before the first update
    buffer_capacity: int = 100_000
    chunk_iterations: int = 4      # iterations per compiled chunk
    eval_every: int = 512          # decisions between evaluations
    eval_episodes: int = 10
    final_eval_episodes: int = 100
    # Episodes per compiled call of every evaluation (final, base-GMM and periodic: one compiled
    # program; a periodic one runs a call and keeps its first eval_episodes); 0 = eval_episodes.
    # High on a GPU, where a batch costs its step latency; low on the CPU, where XLA deadlocks on
    # large batches (BENCHMARKS.md, "Evaluation batches").
    final_eval_batch: int = 0
    checkpoint_every: int = 2048   # decisions between checkpoints
    residual_scale: float = 0.3    # resgmm: residual = scale * max_speed * action
    demo_episodes: int = 20        # sac: expert episodes put into the buffer first
    noise: float = 0.01            # observed-target noise std (m)
    sensor: bool = True
    reward: str = "sparse"
    reward_scale: float = 100.0    # stored reward = scale x env reward (the original code: 100 x success)
    episode_steps: int = 300
    image_size: int = 64
    camera_fovy: float = 0.0       # lever / door: the sensor camera's vertical field of view (deg); 0: the MJCF's
    camera_mount: str = "world"    # lever: its depth camera fixed in the world, or "robot": on the robot's base
    physics: str = "jax"           # MJX implementation: "jax" | "warp" (NVIDIA GPUs; BENCHMARKS.md, "Warp")
    # The fraction of the episode left in the SAC state, and the time limit treated as terminal
    # (Pardo et al., 2018): without a clock the critic values a state by whether it would *ever*
    # succeed (BENCHMARKS.md, "Time-aware critic"). False is the paper's state.
    time_aware: bool = True
    sac: sac.SacConfig = sac.SacConfig()   # the same SAC for every agent
    delta: adapt.DeltaConfig = adapt.DeltaConfig()
    skill: skill_lib.SkillConfig = skill_lib.SkillConfig()
    # A file of demonstrations to fit the skill to (refine/demo_file.py: .npz or .csv); "" = the
    # env's scripted expert (skill.n_demos of them, drawn with skill.demo_seed).
    demos: str = ""
    # How far (m) a demo from a file may end from its target; the env layers set it per task.
    demo_tolerance: float = demo_file.GOAL_TOLERANCE
    cache_dir: str = "runs/cache"

    def __post_init__(self):
        if self.agent not in agents.AGENTS:
            raise ValueError(f"unknown agent {self.agent!r}; valid agents: {list(agents.AGENTS)}")
        for name in ("num_envs", "interactions", "window", "updates_per_iteration", "buffer_capacity",
                     "chunk_iterations", "eval_every", "eval_episodes", "final_eval_episodes",
                     "checkpoint_every", "episode_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.final_eval_batch < 0:
            raise ValueError(f"final_eval_batch must be >= 0 (0 = eval_episodes), got {self.final_eval_batch}")
        if self.warmup < 0 or self.demo_episodes < 0:
            raise ValueError(f"warmup and demo_episodes must be >= 0, got {self.warmup}, {self.demo_episodes}")
        for f in dataclasses.fields(self):   # NaN / inf pass every comparison below
            if isinstance(getattr(self, f.name), float) and not math.isfinite(getattr(self, f.name)):
                raise ValueError(f"{f.name} must be a finite number, got {getattr(self, f.name)}")
        if self.reward not in REWARDS:
            raise ValueError(f"unknown reward {self.reward!r}; valid rewards: {list(REWARDS)}")
        if not self.demo_tolerance > 0:
            raise ValueError(f"demo_tolerance must be > 0 (m), got {self.demo_tolerance}")
        if not self.reward_scale > 0:
            raise ValueError(f"reward_scale must be > 0, got {self.reward_scale}")
        if not self.noise >= 0:
            raise ValueError(f"noise must be >= 0, got {self.noise}")
        if not 0 <= self.residual_scale:
            raise ValueError(f"residual_scale must be >= 0, got {self.residual_scale}")
        if not 0 <= self.camera_fovy < 180:
            raise ValueError(f"camera_fovy must be in [0, 180) degrees (0: the MJCF's), got {self.camera_fovy}")
        if self.physics not in PHYSICS:
            raise ValueError(f"unknown physics {self.physics!r}; valid: {list(PHYSICS)}")
        if self.camera_mount not in CAMERA_MOUNTS:
            raise ValueError(f"unknown camera_mount {self.camera_mount!r}; valid: {list(CAMERA_MOUNTS)}")
        if self.camera_mount != "world" and self.env != "lever":
            raise ValueError(f"camera_mount sets the lever's depth camera; {self.env} has none to move "
                             f"(got {self.camera_mount!r})")
        if self.camera_fovy and self.env == "peg":
            raise ValueError(f"camera_fovy sets the lever's and door's camera; peg has none (got {self.camera_fovy})")
        if self.buffer_capacity < self.num_envs:
            raise ValueError(f"buffer_capacity ({self.buffer_capacity}) must hold one iteration ({self.num_envs})")

    @property
    def eval_batch(self) -> int:
        """Episodes per call of every evaluation: one batch size, so one compiled program."""
        return min(self.final_eval_batch or self.eval_episodes, self.final_eval_episodes)

    @property
    def decisions_per_chunk(self) -> int:
        return self.num_envs * self.chunk_iterations

    @property
    def buffer_rows(self) -> int:
        """Replay slots allocated: buffer_capacity, or fewer where the run never stores that many
        (its chunks' decisions plus sac's demo steps); sampling depends on the filled size only,
        so the cut changes nothing but memory."""
        return replay_rows(**{k: getattr(self, k) for k in REPLAY_ROW_KEYS})

    def env_overrides(self) -> dict:
        return {"target_noise": self.noise, "sensor": self.sensor, "reward": self.reward,
                "episode_steps": self.episode_steps, "image_size": self.image_size,
                **({"camera_fovy": self.camera_fovy} if self.camera_fovy else {}),
                **({"camera_mount": self.camera_mount} if self.camera_mount != "world" else {}),
                **({"physics": self.physics} if self.physics != "jax" else {})}


@struct.dataclass
class TrainState:
    """A whole run's state. env: batched env State (num_envs); obs: batched SAC obs.
    settings: a sweep's traced per-run numbers (None: the config's values)."""

    env: State
    obs: dict
    agent: sac.SacState
    buffer: replay.ReplayBuffer
    key: jax.Array
    decisions: jax.Array     # () int32 transitions stored
    env_steps: jax.Array     # () int32
    episodes: jax.Array      # () int32 training episodes finished
    successes: jax.Array     # () int32 of which succeeded
    settings: RunSettings | None = None
    # The policy of the best evaluation so far (`keep_best`): the actor's inputs, i.e. the agent's
    # params and state statistics; best_success () float32 (-1 before the first evaluation) and
    # best_decisions () int32, the decision it was evaluated at. Last, so that a checkpoint
    # written before they existed still reads back (checkpoint.restore_step).
    best_policy: dict | None = None
    best_success: jax.Array | None = None
    best_decisions: jax.Array | None = None


@dataclasses.dataclass(frozen=True)
class Program:
    """The jitted functions of one run (built once by `build`)."""

    cfg: TrainConfig
    env: MjxEnv
    spec: agents.AgentSpec
    skill: skill_lib.Skill
    with_image: bool
    init: callable
    chunk: callable       # (ts, learn) -> (ts, metrics); learn False while warming up
    evaluate: callable
    add_demos: callable | None
    keep_best: callable   # `keep_best`, jitted


@dataclasses.dataclass(frozen=True, eq=False)
class Setup:
    """What every piece of the program reads: the config, the env, the agent, the fitted skill
    and the base skill's GMR conditioning (computed once)."""

    cfg: TrainConfig
    env: MjxEnv
    spec: agents.AgentSpec
    skill: skill_lib.Skill
    base_cond: gmr.Conditional
    with_image: bool
    cpu_unroll: bool   # unroll the scans that hold a strided-conv encoder (XLA:CPU runs them slowly in a loop)
    label_dim: int     # the target-error label stored per transition (`sac.error_prediction`), 0 = none


def make_setup(cfg: TrainConfig, env: MjxEnv, skill: skill_lib.Skill) -> Setup:
    spec = agents.make_spec(cfg.agent, cfg.window, cfg.delta, cfg.residual_scale,
                            skill.gmm.n_components, skill.dim)
    with_image = cfg.sensor
    # XLA:CPU runs convolutions inside a scan slowly (BENCHMARKS.md, "Convolutions inside a scan
    # on the CPU"); the default patch encoder is matrix products only.
    cpu_unroll = with_image and not cfg.sac.encoder_patches and jax.default_backend() == "cpu"
    # without an image there is no latent to teach: the label is not stored, the run is the plain one
    label_dim = agents.ERROR_LABEL_DIM if with_image and spec.learns and cfg.sac.error_prediction > 0 else 0
    return Setup(cfg, env, spec, skill, skill_lib.condition(skill.gmm), with_image, cpu_unroll, label_dim)


def _reset(env: MjxEnv, key: jax.Array, settings: RunSettings | None) -> State:
    return env.reset(key, target_noise=None if settings is None else settings.noise)


def _reset_done(env: MjxEnv, state: State, done: jax.Array, key: jax.Array, settings: RunSettings | None) -> State:
    return select(done, _reset(env, key, settings), state)


def observe(su: Setup, s: State) -> dict:
    """What SAC sees of one env state."""
    return agents.sac_obs(su.env, s, su.with_image, su.cfg.time_aware)


def label(su: Setup, env_state: State) -> jax.Array | None:
    """The transitions' labels (num_envs, L) for a batched env state, or None without them."""
    return jax.vmap(agents.target_error)(env_state) if su.label_dim else None


def obs_spec(su: Setup) -> dict:
    s = jax.eval_shape(su.env.reset, jax.random.key(0))
    return jax.eval_shape(lambda x: observe(su, x), s)


def act(su: Setup, agent_state, obs, key, deterministic):
    if not su.spec.learns:
        return jnp.zeros(obs["state"].shape[:-1] + (1,))
    return sac.act(agent_state, obs, key, deterministic)


def step_all(su: Setup, env_state, action, settings, base=False):
    """One decision of every env."""
    scales = None if settings is None else settings.delta_scales
    return jax.vmap(lambda s, a: agents.decision(su.env, su.spec, su.skill, su.base_cond, s, a, scales, base))(
        env_state, action)


def terminal(su: Setup, s):
    # Time-aware: the episode clock is in the state, so the time limit is a true terminal.
    return s.terminated | s.truncated if su.cfg.time_aware else s.terminated


def reset_all(su: Setup, keys, settings):
    return jax.vmap(lambda k: _reset(su.env, k, settings))(keys)


def init(su: Setup, key, settings: RunSettings | None = None) -> TrainState:
    """Reset envs, a fresh agent and an empty buffer."""
    cfg, spec = su.cfg, su.spec
    k_env, k_agent, k_run = jax.random.split(key, 3)
    env_state = reset_all(su, jax.random.split(k_env, cfg.num_envs), settings)
    obs = jax.vmap(lambda s: observe(su, s))(env_state)
    spec_obs = obs_spec(su)
    agent_state = sac.init(k_agent, cfg.sac, spec_obs, max(spec.action_dim, 1),
                           None if settings is None else settings.hparams, su.label_dim)
    buffer = replay.init(cfg.buffer_rows, replay.transition_spec(spec_obs, max(spec.action_dim, 1), su.label_dim))
    zero = jnp.zeros((), jnp.int32)
    return TrainState(env_state, obs, agent_state, buffer, k_run, zero, zero, zero, zero, settings,
                      policy_of(agent_state), jnp.full((), -1.0, jnp.float32), zero)


def policy_of(agent: sac.SacState) -> dict:
    """What the deterministic policy reads of an agent (sac.act): its params and state statistics."""
    return {"params": agent.params, "state_stats": agent.state_stats}


def keep_best(best_policy: dict, best_success, best_decisions, agent: sac.SacState, decisions, success) -> dict:
    """TrainState's best_policy, best_success and best_decisions (as a dict, for ts.replace) after
    an evaluation of `agent` at `decisions` with success rate `success` (()): the agent's policy
    if it is at least the best so far (a tie keeps the later, longer-trained policy), else the
    kept one. Select on the periodic evaluations' episodes only, so that the final episodes score
    the kept policy unbiased."""
    better = success >= best_success
    pick = lambda new, old: jnp.where(better, new, old)
    return {"best_policy": jax.tree.map(pick, policy_of(agent), best_policy),
            "best_success": pick(success.astype(jnp.float32), best_success),
            "best_decisions": pick(decisions, best_decisions)}


def without_kept_policy(ts: TrainState) -> TrainState:
    """`ts` as checkpoints written before runs kept their best-evaluated policy hold it (the
    `older` layout of checkpoint.restore_step): such a run resumes and deploys, its selection
    starting again at the resume."""
    return ts.replace(best_policy=None, best_success=None, best_decisions=None)


def best_agent(ts: TrainState) -> sac.SacState:
    """The agent with the best-evaluated policy (`keep_best`) in place of its current one."""
    return ts.agent.replace(**ts.best_policy)


def iteration(su: Setup, ts: TrainState, learn: bool):
    """One decision of every env, stored, done envs reset, then the SAC updates (if `learn`)."""
    cfg, spec, env, n = su.cfg, su.spec, su.env, su.cfg.num_envs
    obs_of = functools.partial(observe, su)
    key, k_act, k_reset, k_upd = jax.random.split(ts.key, 4)
    agent_state = sac.observe(ts.agent, ts.obs["state"]) if spec.learns else ts.agent
    action = act(su, agent_state, ts.obs, k_act, False)
    env_state, info = step_all(su, ts.env, action, ts.settings)
    next_obs = jax.vmap(obs_of)(env_state)
    done = env_state.done
    transition = replay.Transition(
        obs=ts.obs, action=action, reward=cfg.reward_scale * info["reward"], next_obs=next_obs,
        terminated=terminal(su, env_state), truncated=env_state.truncated, label=label(su, ts.env),
    )
    buffer = replay.add(ts.buffer, transition)
    env_state = jax.vmap(lambda s, d, k: _reset_done(env, s, d, k, ts.settings))(
        env_state, done, jax.random.split(k_reset, n))
    obs = jax.tree.map(lambda a, b: jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), a, b),
                       jax.vmap(obs_of)(env_state), next_obs)
    def updated():
        return sac.update_from_buffer(agent_state, buffer, k_upd, cfg.updates_per_iteration,
                                      unroll=cfg.updates_per_iteration if su.cpu_unroll else 1)

    # One program for warm-up and training (a compile less per run): `learn` is a traced flag,
    # unbatched under a sweep's vmap, so the cond stays a branch and warm-up skips the updates.
    # Its zero update metrics are dropped by the host (COLLECT_METRICS).
    _, no_metrics = jax.eval_shape(updated)
    agent_state, metrics = jax.lax.cond(
        learn, updated, lambda: (agent_state, jax.tree.map(lambda m: jnp.zeros(m.shape, m.dtype), no_metrics)))
    metrics = {**metrics,
               "train_reward": jnp.mean(info["reward"]),
               "episodes_done": jnp.sum(done).astype(jnp.int32),
               "episodes_succeeded": jnp.sum(done & info["success"]).astype(jnp.int32)}
    ts = ts.replace(
        env=env_state, obs=obs, agent=agent_state, buffer=buffer, key=key,
        decisions=ts.decisions + n, env_steps=ts.env_steps + jnp.sum(info["steps"]),
        episodes=ts.episodes + metrics["episodes_done"],
        successes=ts.successes + metrics["episodes_succeeded"],
    )
    return ts, metrics


def chunk(su: Setup, ts: TrainState, learn: bool | jax.Array):
    """`chunk_iterations` iterations in one scan; the metrics averaged over them."""
    best = ts.best_policy   # passed around the scan: the iterations do not touch it
    ts, metrics = jax.lax.scan(lambda c, _: iteration(su, c, learn), ts.replace(best_policy=None), None,
                               length=su.cfg.chunk_iterations, unroll=su.cfg.chunk_iterations if su.cpu_unroll else 1)
    return ts.replace(best_policy=best), jax.tree.map(lambda m: jnp.mean(m.astype(jnp.float32)), metrics)


def evaluate(su: Setup, agent_state: sac.SacState, keys: jax.Array, base=False, settings: RunSettings | None = None):
    """Deterministic episodes, one per key of `keys` (E,), in parallel; base=True runs the base
    GMM instead of the agent, whatever the agent (a traced flag, so the base-GMM and agent
    evaluations share one compile per batch size). An episode depends on its key only, not
    on the batch it runs in."""
    n_decisions = math.ceil(su.cfg.episode_steps / su.spec.window) + 1
    env_state = reset_all(su, keys, settings)
    k_run = jax.random.key(0)  # the deterministic policy draws nothing
    def body(carry, k):
        s, ret, success, done = carry
        obs = jax.vmap(lambda x: observe(su, x))(s)
        a = act(su, agent_state, obs, k, True)
        s2, info = step_all(su, s, a, settings, base=base)
        live = ~done
        ret = ret + jnp.where(live, info["reward"], 0.0)
        success = success | (live & info["success"])
        return (s2, ret, success, done | s2.done), None

    z = jnp.zeros(keys.shape[0])
    init = (env_state, z, z.astype(bool), z.astype(bool))
    (_, ret, success, _), _ = jax.lax.scan(body, init, jax.random.split(k_run, n_decisions))
    return {"success": success.astype(jnp.float32), "return": ret}


def add_demos(su: Setup, ts: TrainState, key: jax.Array) -> TrainState:
    """Run the scripted expert (true target) and store its steps as SAC transitions (the sac
    agent's demos). Call on an empty buffer: live rows are packed first and the fill count set
    to them."""
    cfg, env = su.cfg, su.env
    obs_of = functools.partial(observe, su)
    env_state = reset_all(su, jax.random.split(key, cfg.demo_episodes), ts.settings)
    target = env_state.info["target_true"]

    def body(carry, _):
        s, done = carry
        obs = jax.vmap(obs_of)(s)
        v = jax.vmap(env.expert_action)(s, target)
        a = jnp.clip(v / env.config.max_speed, -1.0, 1.0)
        s2, info = step_all(su, s, a, ts.settings)
        t = replay.Transition(obs=obs, action=a, reward=cfg.reward_scale * info["reward"],
                              next_obs=jax.vmap(obs_of)(s2), terminated=terminal(su, s2),
                              truncated=s2.truncated, label=label(su, s))
        return (s2, done | s2.done), (t, ~done)

    init = (env_state, jnp.zeros(cfg.demo_episodes, bool))
    _, (t, live) = jax.lax.scan(body, init, None, length=cfg.episode_steps)
    t, live = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), (t, live))
    order = jnp.argsort(~live, stable=True)
    buffer = replay.add(ts.buffer, jax.tree.map(lambda x: x[order], t))
    n_live = jnp.sum(live).astype(jnp.int32)
    buffer = buffer.replace(position=n_live % buffer.capacity, size=n_live)
    return ts.replace(buffer=buffer)


def build(cfg: TrainConfig, env: MjxEnv, skill: skill_lib.Skill) -> Program:
    """The jitted pieces for `cfg` on `env` with the fitted `skill`."""
    su = make_setup(cfg, env, skill)
    demos = None
    if cfg.agent == "sac" and cfg.demo_episodes > 0:
        if cfg.demo_episodes * cfg.episode_steps > cfg.buffer_capacity:
            raise ValueError(f"buffer_capacity ({cfg.buffer_capacity}) must hold the demo steps "
                             f"({cfg.demo_episodes} x {cfg.episode_steps})")
        demos = jax.jit(functools.partial(add_demos, su))
    return Program(
        cfg=cfg, env=env, spec=su.spec, skill=skill, with_image=su.with_image,
        init=jax.jit(functools.partial(init, su)),
        chunk=jax.jit(functools.partial(chunk, su)),
        evaluate=jax.jit(functools.partial(evaluate, su)),
        add_demos=demos,
        keep_best=jax.jit(keep_best),
    )
