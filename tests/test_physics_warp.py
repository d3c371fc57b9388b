"""`physics="warp"`: MJX's Warp implementation behind the same env API.

The option's errors run everywhere; the physics checks need warp-lang (the `gpu` extra) and are
skipped without it. Warp also runs on a CPU (slowly), so a CPU with warp-lang checks the same
things a GPU does: the peg expert inserts as in C MuJoCo, and the trainer's reset-on-done
merge keeps Warp's contact buffer (shared by all envs of a call) whole.
"""
import functools
import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

import envs
from envs import expert
from envs.base import select, take, world_welded_geoms
from sacgmm_jax.refine.trainer import TrainConfig

HAS_WARP = importlib.util.find_spec("warp") is not None
needs_warp = pytest.mark.skipif(not HAS_WARP, reason="warp-lang not installed (pip install 'sacgmm-jax[gpu]')")
B = 4


def test_unknown_physics_is_named():
    with pytest.raises(ValueError, match="physics must be one of .*'bullet'"):
        envs.make("peg", physics="bullet")
    with pytest.raises(ValueError, match="unknown physics 'bullet'"):
        TrainConfig(env="peg", physics="bullet")
    with pytest.raises(ValueError, match="warp_worlds must be >= 1, got 0"):
        envs.make("lever", warp_worlds=0)


def test_physics_reaches_the_env_only_when_set():
    assert "physics" not in TrainConfig(env="lever").env_overrides()
    assert TrainConfig(env="lever", physics="warp").env_overrides()["physics"] == "warp"


@pytest.mark.skipif(HAS_WARP, reason="warp-lang is installed")
def test_warp_without_warp_lang_says_what_to_install():
    with pytest.raises(ValueError, match=r"needs the warp-lang package \(pip install 'sacgmm-jax\[gpu\]'\)"):
        envs.make("peg", physics="warp")


@needs_warp
def test_warp_peg_expert_inserts_like_c():
    """The same 4 episodes (the JAX implementation's resets) inserted by the expert under Warp
    end within 2 control steps of C MuJoCo's, as test_env_peg checks for MJX-JAX."""
    env = envs.make("peg", physics="warp", warp_worlds=B)
    ref = envs.make("peg")
    keys = jax.random.split(jax.random.key(0), B)
    states = jax.jit(jax.vmap(env.reset))(keys)
    assert states.data.impl == mjx.Impl.WARP
    np.testing.assert_allclose(states.info["target_true"], jax.jit(jax.vmap(ref.reset))(keys).info["target_true"])
    step = jax.jit(jax.vmap(lambda s: env.step(s, env.expert_action(s, s.info["target_true"]))))
    s, done_at = states, np.full(B, -1)
    for t in range(60):
        s = step(s)
        newly = np.asarray(s.metrics["success"] > 0) & (done_at < 0)
        done_at[newly] = t + 1
    assert np.all(done_at > 0), done_at
    cfg = ref.config
    policy = jax.jit(functools.partial(
        expert.align_then_descend, hover=cfg.expert_hover, depth=cfg.expert_depth, align_tol=cfg.expert_align_tol,
        gain=cfg.expert_gain, max_speed=cfg.max_speed))
    c_states = jax.jit(jax.vmap(ref.reset))(keys)
    for i in range(B):
        one = take(c_states, i)
        target = np.asarray(one.info["target_true"], np.float32)
        success, steps = ref.c_episode(mjx.get_data(ref.mj_model, one.data), target,
                                       lambda pose, aim=target: policy(pose.astype(np.float32), aim))
        assert success and abs(steps - done_at[i]) <= 2, (i, steps, done_at[i])


@needs_warp
def test_warp_select_keeps_the_shared_contact_buffer():
    """Resetting the done envs of a batch (the trainer's merge, inside its vmap) mixes the
    per-env fields and keeps the contact buffer (one for all envs) whole, so the batch steps on.
    (A leaf-by-leaf where in the trainer's chunk made Warp's step refuse a contact field of
    leading dim num_envs instead of naconmax.)"""
    env = envs.make("lever", physics="warp", warp_worlds=B)
    a = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(1), B))
    b = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(2), B))
    done = jnp.array([True, False, True, False])
    merged = jax.jit(jax.vmap(select))(done, a, b)
    np.testing.assert_array_equal(merged.data.qpos, jnp.where(done[:, None], a.data.qpos, b.data.qpos))
    assert merged.data._impl.contact__dist.shape == a.data._impl.contact__dist.shape
    stepped = jax.jit(jax.vmap(env.step))(merged, jnp.zeros((B, 3)))
    assert np.all(np.isfinite(np.asarray(stepped.data.qpos)))


@pytest.mark.parametrize("name", ["lever", "door"])
def test_pose_geoms_reproduces_the_forward_pass(name):
    """`pose_geoms` computes the placed object's world-welded geoms as MJX-JAX's forward pass
    does (the values Warp would otherwise leave at the model's place), and moves them when the
    base's pose in the data moves."""
    env = envs.make(name)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(3), B))
    geoms = world_welded_geoms(env.mj_model, env._base)
    assert len(geoms) > 0
    wiped = states.data.replace(geom_xpos=states.data.geom_xpos.at[:, geoms].set(0.0),
                                geom_xmat=states.data.geom_xmat.at[:, geoms].set(0.0))
    posed = jax.vmap(env.pose_base_geoms)(wiped)
    np.testing.assert_allclose(posed.geom_xpos, states.data.geom_xpos, atol=1e-6)
    np.testing.assert_allclose(posed.geom_xmat, states.data.geom_xmat, atol=1e-6)
    shifted = jax.vmap(env.pose_base_geoms)(wiped.replace(xpos=wiped.xpos.at[:, env._base, 0].add(0.03)))
    np.testing.assert_allclose(shifted.geom_xpos[:, geoms, 0] - states.data.geom_xpos[:, geoms, 0], 0.03, atol=1e-6)


@needs_warp
@pytest.mark.parametrize("name", ["lever", "door"])
def test_warp_places_the_object_and_renders_it_like_jax(name):
    """Under Warp the object's base geoms sit where the episode placed them (Warp poses geoms
    welded to the world only from the model), and the sensor image is the JAX implementation's."""
    keys = jax.random.split(jax.random.key(41), B)
    warp, ref = envs.make(name, physics="warp", warp_worlds=B), envs.make(name)
    w, j = jax.jit(jax.vmap(warp.reset))(keys), jax.jit(jax.vmap(ref.reset))(keys)
    geoms = world_welded_geoms(ref.mj_model, ref._base)
    np.testing.assert_allclose(w.data.geom_xpos[:, geoms], j.data.geom_xpos[:, geoms], atol=1e-6)
    step_w = jax.jit(jax.vmap(lambda s: warp.step(s, warp.expert_action(s, s.info["target_true"]))))
    step_j = jax.jit(jax.vmap(lambda s: ref.step(s, ref.expert_action(s, s.info["target_true"]))))
    for _ in range(10):
        w, j = step_w(w), step_j(j)
    np.testing.assert_allclose(w.data.geom_xpos[:, geoms], j.data.geom_xpos[:, geoms], atol=1e-6)
    image_w, image_j = jax.jit(jax.vmap(warp.sensor_image))(w), jax.jit(jax.vmap(ref.sensor_image))(j)
    off = np.abs(np.asarray(image_w) - np.asarray(image_j)) > 0.01
    assert off.mean() < 0.03, off.mean()
