"""Demonstrations from an env's scripted expert, for fitting the skill GMM.

Works for any registered env that provides `expert_action(state, target) -> (3,)`, keeps the
true target in `state.info["target_true"]` and reports `state.metrics["success"]` (1.0 on
the step that succeeds). The expert is guided by the *true* target (the observation noise is
what SAC later has to correct), while the robot starts where the env puts it, relative to the
observed target; runs record their demos at the task's default noise
(`sacgmm_jax/experiment/caches.py:demo_env`), so one skill serves every noise level.

A demo is the pose sequence from reset to the first successful step. Velocities are forward
differences divided by `ctrl_dt` (zero at the last kept pose), the same convention as the
original SAC-GMM data loaders. Episodes are padded to a common length T with their last pose
and zero velocity; `length` says how many entries are real.
"""
from __future__ import annotations

import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs.base import MjxEnv, State

DEMO_KEYS = ("pose", "velocity", "length", "target")


def expert_episode(env: MjxEnv, key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """One expert episode aimed at the true target.

    Returns pose (T+1, 3) from reset on, success (T,) and terminated (T,) bools per step,
    and the true target (3,). T = `env.config.episode_steps`. vmap over `key` for a batch.
    """
    state = env.reset(key)
    target = state.info["target_true"]

    def body(s: State, _):
        s = env.step(s, env.expert_action(s, target))
        return s, (s.obs["pose"], s.metrics["success"] > 0.5, s.terminated)

    _, (poses, success, terminated) = jax.lax.scan(body, state, None, length=env.config.episode_steps)
    poses = jnp.concatenate([state.obs["pose"][None], poses], axis=0)
    return poses, success, terminated, target


@functools.partial(jax.jit, static_argnums=0)
def expert_episodes(env: MjxEnv, keys: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """`expert_episode` over a batch of keys (B,): every output gains a leading B axis.

    Jitted with the env as a static argument, so one compile per (env, batch) is reused.
    """
    return jax.vmap(lambda k: expert_episode(env, k))(keys)


def _first_success(success: np.ndarray, terminated: np.ndarray) -> np.ndarray:
    """Index of the first successful step per episode, -1 where it failed first or never succeeded."""
    steps = np.arange(success.shape[1])
    big = success.shape[1]
    first_success = np.where(success, steps, big).min(axis=1)
    first_fail = np.where(terminated & ~success, steps, big).min(axis=1)
    return np.where(first_success < first_fail, first_success, -1)


def collect_demos(
    env: MjxEnv, key: jax.Array, n: int = 20, *, max_attempts: int | None = None, batch: int | None = None
) -> dict[str, np.ndarray]:
    """n successful expert demos, deterministic given `key`.

    Episodes run `batch` at a time (default n) under one jitted vmap; the kept demos are the
    first n successes in key order. max_attempts (default 4 n) bounds the episodes tried.

    Returns numpy arrays: pose (n, T, 3), velocity (n, T, 3), length (n,) int, target (n, 3),
    with T the longest kept demo.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    batch = batch or n
    max_attempts = max_attempts or 4 * n
    if batch < 1 or max_attempts < n:
        raise ValueError(f"need batch >= 1 and max_attempts >= n, got batch={batch}, max_attempts={max_attempts}")
    n_chunks = -(-max_attempts // batch)
    keys = jax.random.split(key, n_chunks * batch).reshape(n_chunks, batch)

    poses, lengths, targets = [], [], []
    for chunk in keys:
        pose, success, terminated, target = jax.device_get(expert_episodes(env, chunk))
        first = _first_success(np.asarray(success), np.asarray(terminated))
        for i in np.flatnonzero(first >= 0):
            poses.append(pose[i, : first[i] + 2])  # reset pose + poses up to the success step
            lengths.append(first[i] + 2)
            targets.append(target[i])
        if len(poses) >= n:
            break
    if len(poses) < n:
        raise RuntimeError(
            f"expert succeeded in only {len(poses)} of {n_chunks * batch} episodes, {n} demos requested"
        )
    poses, lengths, targets = poses[:n], np.asarray(lengths[:n]), np.stack(targets[:n])
    horizon = int(lengths.max())
    pose = np.stack([np.concatenate([p, np.repeat(p[-1:], horizon - len(p), axis=0)]) for p in poses])
    velocity = np.zeros_like(pose)
    velocity[:, :-1] = np.diff(pose, axis=1) / env.config.ctrl_dt  # padding repeats, so its diff is 0
    return {"pose": pose, "velocity": velocity, "length": lengths, "target": targets}


def save_demos(path, demos: dict[str, np.ndarray]) -> None:
    """Write demos (as returned by `collect_demos`) to an .npz file (a path or a binary file)."""
    missing = [k for k in DEMO_KEYS if k not in demos]
    if missing:
        raise ValueError(f"demos lack key(s) {missing}; required: {list(DEMO_KEYS)}")
    np.savez(path, **{k: np.asarray(demos[k]) for k in DEMO_KEYS})


def load_demos(path: str | Path) -> dict[str, np.ndarray]:
    """Read demos written by `save_demos`."""
    with np.load(path) as f:
        missing = [k for k in DEMO_KEYS if k not in f.files]
        if missing:
            raise ValueError(f"{path} lacks key(s) {missing}; required: {list(DEMO_KEYS)}")
        return {k: f[k] for k in DEMO_KEYS}
