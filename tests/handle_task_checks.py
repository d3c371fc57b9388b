"""Checks shared by the lever and door env tests (imported by test_env_lever.py / test_env_door.py).

Everything runs at batch 4 through one set of jitted functions per env, so each env compiles
reset, step, expert and render once.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs import camera
from envs.handle_task import HandleTaskEnv

BATCH = 4


@dataclasses.dataclass(frozen=True)
class Compiled:
    env: HandleTaskEnv
    reset: Callable
    step: Callable
    expert: Callable
    image: Callable
    cast: Callable
    kinematic: Callable


def compile_env(env: HandleTaskEnv) -> Compiled:
    def kinematic(state):
        return env.pose_base_geoms(mjx.kinematics(env.placed_model(state.info["object_pos"]), state.data))

    def kinematic_image(state):
        return env.sensor_image(state.replace(data=kinematic(state)))

    def kinematic_cast(state):
        return camera.cast(env.camera, env.placed_model(state.info["object_pos"]), kinematic(state))

    return Compiled(
        env=env,
        reset=jax.jit(jax.vmap(env.reset)),
        step=jax.jit(jax.vmap(env.step)),
        expert=jax.jit(jax.vmap(env.expert_action)),
        image=jax.jit(jax.vmap(kinematic_image)),
        cast=jax.jit(jax.vmap(kinematic_cast)),
        kinematic=jax.jit(jax.vmap(kinematic)),
    )


def keys(seed: int, n: int = BATCH) -> jax.Array:
    return jax.random.split(jax.random.key(seed), n)


def run_expert(c: Compiled, seed: int, offset: np.ndarray, steps: int):
    """Expert aimed at target_true + offset for `steps` steps (stops once all are done).

    Returns (succeeded (B,) bool, max progress (B,), grasped (B,) bool).
    """
    state = c.reset(keys(seed))
    succeeded = np.zeros(BATCH, bool)
    progress = np.zeros(BATCH)
    for _ in range(steps):
        state = c.step(state, c.expert(state, state.info["target_true"] + offset))
        succeeded |= np.asarray(state.metrics["success"]) > 0.5
        progress = np.maximum(progress, np.asarray(state.metrics["progress"]))
        if np.all(np.asarray(state.done)):
            break
    return succeeded, progress, np.asarray(state.info["grasped"])


def shift_object(c: Compiled, state, delta: np.ndarray):
    """The batch `state` with the object's base (and so the true target) moved by `delta` (3,)."""
    delta = jnp.asarray(delta, jnp.float32)
    info = {**state.info, "object_pos": state.info["object_pos"] + delta, "target_true": state.info["target_true"] + delta}
    return state.replace(info=info)


def gripper_at(state, pos: jax.Array):
    """The batch `state` with the TCP teleported to `pos` (B, 3) (kinematics not yet updated)."""
    return state.replace(data=state.data.replace(qpos=state.data.qpos.at[:, 0:3].set(pos)))


def check_c_model_agrees(c: Compiled) -> None:
    """C MuJoCo builds and steps the same model, and puts the handle where MJX's reset says."""
    state = c.reset(keys(0))
    for i in range(BATCH):
        m = c.env.c_model(np.asarray(state.info["object_pos"][i]))
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(state.data.qpos[i])
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(d.site("handle").xpos, state.info["target_true"][i], atol=1e-5)
    d.ctrl[:3] = (0.05, 0.0, -0.05)
    for _ in range(50):
        mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos))
    np.testing.assert_allclose(d.qvel[:3], d.ctrl[:3], atol=5e-3)  # velocity actuators track the command


def check_structure_and_spec(c: Compiled) -> None:
    s0 = c.reset(keys(1))
    s1 = c.step(s0, jnp.zeros((BATCH, 3)))
    assert jax.tree.structure(s0) == jax.tree.structure(s1)
    for a, b in zip(jax.tree.leaves(s0), jax.tree.leaves(s1)):
        assert a.shape == b.shape and a.dtype == b.dtype
    spec = c.env.observation_spec()
    size = c.env.config.image_size
    assert spec["image"].shape == (c.env.image_channels, size, size)
    for name, leaf in spec.items():
        assert s1.obs[name].shape == (BATCH, *leaf.shape), name
        assert s1.obs[name].dtype == leaf.dtype, name
    assert set(s0.metrics) == set(s1.metrics)
    assert np.all(np.asarray(s1.obs["image"]) >= 0) and np.all(np.asarray(s1.obs["image"]) <= 1)


def check_deterministic(c: Compiled) -> None:
    actions = 0.1 * jax.random.normal(jax.random.key(5), (6, BATCH, 3))

    def roll(seed):
        s = c.reset(keys(seed))
        for a in actions:
            s = c.step(s, a)
        return s

    a, b, other = roll(2), roll(2), roll(3)
    for x, y in zip(jax.tree.leaves(a.obs) + [a.data.qpos], jax.tree.leaves(b.obs) + [b.data.qpos]):
        np.testing.assert_array_equal(x, y)
    # the 4 vmapped envs are placed differently, and another key places them elsewhere
    xy = np.asarray(a.info["target_true"][:, :2])
    assert np.min(np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(BATCH)) > 1e-3
    assert not np.allclose(xy, other.info["target_true"][:, :2])


def check_target_noise(c: Compiled) -> None:
    s = c.reset(keys(7))
    err = np.asarray(s.obs["target"] - s.info["target_true"])
    noise = c.env.config.target_noise
    assert np.all(np.abs(err) < 5 * noise) and np.std(err) > 0.2 * noise
    moved = c.step(s, jnp.zeros((BATCH, 3)))
    np.testing.assert_array_equal(moved.obs["target"], s.obs["target"])  # drawn once per episode


def check_no_leakage(c: Compiled) -> None:
    """Moving only the true target (the object) changes no observation except the image."""
    s = c.reset(keys(8))
    t = shift_object(c, s, np.array([0.02, 0.01, 0.0]))
    action = jnp.tile(jnp.array([0.05, 0.05, -0.02]), (BATCH, 1))
    for _ in range(3):
        s, t = c.step(s, action), c.step(t, action)
    for name in ("pose", "target"):
        np.testing.assert_array_equal(s.obs[name], t.obs[name])
    assert not np.allclose(c.image(s), c.image(t))


def handle_pixels(c: Compiled, state) -> tuple[np.ndarray, np.ndarray]:
    """Pixel (row, col) ints (B, 2) and planar depth (B,) of the true handle point in the camera."""
    data = c.kinematic(state)
    rc, depth = jax.vmap(lambda d, p: camera.project(c.env.camera, d, p))(data, state.info["target_true"])
    return np.floor(np.asarray(rc)).astype(int), np.asarray(depth)


def check_sensor_sees_handle(c: Compiled, state) -> np.ndarray:
    """The pixel onto which the true handle projects shows the handle geom at about its depth.

    Returns the (B, 2) pixels.
    """
    rc, depth = handle_pixels(c, state)
    size = c.env.config.image_size
    assert np.all((rc >= 0) & (rc < size)), rc
    dist, geom = (np.asarray(x) for x in c.cast(state))
    b = np.arange(BATCH)
    handle = c.env.mj_model.geom("handle").id
    np.testing.assert_array_equal(geom[b, rc[:, 0], rc[:, 1]], handle)
    # the site is on the capsule's axis: the surface is at most a radius (+ slant) nearer
    gap = depth - dist[b, rc[:, 0], rc[:, 1]]
    assert np.all((gap > -1e-4) & (gap < 0.02)), gap
    return rc


def check_moving_target_moves_image(c: Compiled, state, min_changed: int = 20) -> None:
    """A 3 cm move of the object moves the handle's pixel and changes >= `min_changed` pixels."""
    rc0 = check_sensor_sees_handle(c, state)
    moved = shift_object(c, state, np.array([0.03, 0.0, 0.0]))
    rc1 = check_sensor_sees_handle(c, moved)
    assert np.all(np.abs(rc1 - rc0).sum(axis=1) >= 2), (rc0, rc1)
    changed = np.abs(np.asarray(c.image(moved)) - np.asarray(c.image(state))) > 0.01
    assert np.all(changed.reshape(len(changed), -1).sum(-1) >= min_changed), changed.reshape(len(changed), -1).sum(-1)


def check_nan_ends_episode(c: Compiled) -> None:
    """A blown-up simulation terminates as a failure, and no NaN reaches the observation."""
    s = c.reset(keys(9))
    bad = s.replace(data=s.data.replace(qvel=s.data.qvel.at[0, 0].set(jnp.nan)))
    out = c.step(bad, jnp.zeros((BATCH, 3)))
    terminated, success = np.asarray(out.terminated), np.asarray(out.metrics["success"])
    assert terminated[0] and success[0] == 0 and float(out.reward[0]) == 0.0
    assert not terminated[1:].any()
    for leaf in jax.tree.leaves(out.obs):
        assert np.all(np.isfinite(np.asarray(leaf)))
