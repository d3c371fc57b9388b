"""Contract every registered env must keep (parametrised over `envs.names()`).

Shapes and pytree structure are checked with `jax.eval_shape` (tracing only, no XLA compile);
one jitted single-env reset per env checks determinism, the noisy observed target and the
`sensor=False` ablation.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.expert_demos import expert_episode

NAMES = envs.names()


@pytest.fixture(scope="module", params=NAMES)
def env(request):
    return envs.make(request.param)


def test_unknown_env_lists_valid_ones():
    assert {"peg"} <= set(NAMES)
    with pytest.raises(ValueError, match=r"unknown env 'nope'; valid envs: \[.*'peg'.*\]"):
        envs.make("nope")


@pytest.mark.parametrize("name", NAMES)
def test_unknown_config_key_lists_valid_keys(name):
    with pytest.raises(ValueError, match=r"unknown config key\(s\) \['no_such_key'\].*valid keys: .*'target_noise'"):
        envs.make(name, no_such_key=1)
    with pytest.raises(ValueError, match="reward"):
        envs.make(name, reward="shaped")


def test_shapes_and_structure(env):
    spec = env.observation_spec()
    size, channels = env.config.image_size, env.image_channels
    assert set(spec) == {"pose", "target", "image"}
    assert spec["pose"].shape == (3,) and spec["target"].shape == (3,)
    assert spec["image"].shape == (channels, size, size) and spec["image"].dtype == jnp.float32
    first = jax.eval_shape(env.reset, jax.random.key(0))
    after = jax.eval_shape(lambda s: env.step(s, jnp.zeros(env.action_size)), first)
    assert jax.tree.structure(first) == jax.tree.structure(after)
    for a, b in zip(jax.tree.leaves(first), jax.tree.leaves(after)):
        assert a.shape == b.shape and a.dtype == b.dtype
    assert after.reward.shape == () and after.terminated.dtype == jnp.bool_
    assert "success" in after.metrics and after.info["target_true"].shape == (3,)
    action = jax.eval_shape(env.expert_action, first, first.info["target_true"])
    assert action.shape == (env.action_size,)


def test_expert_episode_traces(env):
    """What `collect_demos` needs: a scanned expert episode over the whole horizon."""
    pose, success, terminated, target = jax.eval_shape(lambda k: expert_episode(env, k), jax.random.key(0))
    steps = env.config.episode_steps
    assert pose.shape == (steps + 1, 3) and success.shape == (steps,) and terminated.shape == (steps,)
    assert target.shape == (3,)


@pytest.mark.parametrize("name", NAMES)
def test_reset_deterministic_noisy_target_sensor_off(name):
    env = envs.make(name, sensor=False, target_noise=0.01)
    reset = jax.jit(env.reset)
    a, b, c = reset(jax.random.key(5)), reset(jax.random.key(5)), reset(jax.random.key(6))
    for k in a.obs:
        np.testing.assert_array_equal(a.obs[k], b.obs[k])
    np.testing.assert_array_equal(a.info["target_true"], b.info["target_true"])
    assert not np.array_equal(a.obs["target"], c.obs["target"])
    err = np.asarray(a.obs["target"] - a.info["target_true"])
    assert np.all(err != 0) and np.all(np.abs(err) < 0.05)
    assert not np.any(np.asarray(a.obs["image"]))


def test_demo_cache_is_keyed_by_the_model(env):
    """Demos cached for one MuJoCo model are not reused after the model changes (an edited XML)."""
    from sacgmm_jax.experiment import caches
    from sacgmm_jax.refine import trainer

    cfg = trainer.TrainConfig(cache_dir="/tmp/cache")
    path = caches.demo_cache_path(env, cfg)
    assert path == caches.demo_cache_path(env, cfg)
    old = env.mj_model.geom_size[0].copy()
    env.mj_model.geom_size[0] *= 1.01
    try:
        assert caches.demo_cache_path(env, cfg) != path
    finally:
        env.mj_model.geom_size[0] = old
    assert caches.demo_cache_path(env, cfg) == path
