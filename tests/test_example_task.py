"""The example task of one's own, examples/button: its API, its physics, its expert, that only the
wrist image tells the target's observation error, and a tiny end-to-end train.py run on it.

About 2-3 min on a 2-core CPU, mostly compiles: the physics cases share one compiled rollout.
"""
from __future__ import annotations

import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import train
from envs.base import select
from examples.button import env as button
from sacgmm_jax.refine import agents
from test_noise_leak import N_FIT, N_TEST, heldout_r2

NAME = "examples.button.env:make"
# episode cases of the one compiled rollout: the expert aimed at the true target + offset (m)
AIMS = {"centre": (0.0, 0.0, 0.0), "6 mm off in x": (0.006, 0.0, 0.0),
        "1 cm off in +x": (0.01, 0.0, 0.0), "1 cm off in -x": (-0.01, 0.0, 0.0),
        "1 cm off in +y": (0.0, 0.01, 0.0), "1 cm off in -y": (0.0, -0.01, 0.0)}
PER_AIM = 12


@pytest.fixture(scope="module", autouse=True)
def _names_unchanged():
    """`envs.make(NAME)` registers NAME on first use; other tests check the list of env names."""
    yield
    envs.base._REGISTRY.pop(NAME, None)


@pytest.fixture(scope="module")
def env():
    return envs.make(NAME, episode_steps=48, image_size=16)


@functools.partial(jax.jit, static_argnums=0)
def aimed_episodes(env, keys, offsets):
    """Expert episodes aimed at the true target + offsets (B, 3), one per key (B,).

    Returns success (B,), the cap's deepest travel (B,) (m), the TCP's final pose (B, 3), the
    step of success (B,) (episode_steps where none) and the true target (B, 3)."""
    def one(key, offset):
        s = env.reset(key)
        aim = s.info["target_true"] + offset

        def body(s, _):
            s2 = env.step(s, env.expert_action(s, aim))
            s2 = select(s.done, s, s2)   # freeze once done
            return s2, (s2.metrics["success"], s2.metrics["pressed"])

        last, (success, pressed) = jax.lax.scan(body, s, None, length=env.config.episode_steps)
        first = jnp.where(success.max() > 0, jnp.argmax(success), env.config.episode_steps)
        return success.max(), pressed.max(), last.obs["pose"], first, s.info["target_true"]

    return jax.vmap(one)(keys, offsets)


@pytest.fixture(scope="module")
def presses(env):
    keys = jax.random.split(jax.random.key(3), len(AIMS) * PER_AIM)
    offsets = jnp.repeat(jnp.asarray(list(AIMS.values()), jnp.float32), PER_AIM, axis=0)
    out = jax.device_get(aimed_episodes(env, keys, offsets))
    return {name: [np.asarray(o[i * PER_AIM:(i + 1) * PER_AIM]) for o in out] for i, name in enumerate(AIMS)}


def test_the_env_has_the_documented_interface(env):
    state = jax.eval_shape(env.reset, jax.random.key(0))
    after = jax.eval_shape(env.step, state, jax.ShapeDtypeStruct((3,), jnp.float32))
    # reset and step meet in scan carries and jnp.where: one structure, shape and dtype per leaf
    assert jax.tree.structure(state) == jax.tree.structure(after)
    assert jax.tree.map(lambda a, b: (a.shape, a.dtype) == (b.shape, b.dtype), state, after)
    assert set(state.obs) == {"pose", "target", "image"}
    assert state.obs["pose"].shape == state.obs["target"].shape == (3,)
    assert state.obs["image"].shape == (env.image_channels, 16, 16) and state.obs["image"].dtype == jnp.float32
    assert state.reward.shape == () and state.reward.dtype == jnp.float32 and not state.reward.weak_type
    assert state.terminated.dtype == state.truncated.dtype == jnp.bool_
    assert "success" in state.metrics and all(m.shape == () and m.dtype == jnp.float32 for m in state.metrics.values())
    assert state.info["target_true"].shape == (3,) and state.info["step"].dtype == jnp.int32
    assert isinstance(env, button.ButtonEnv) and env.config.episode_steps == 48
    assert env.action_size == 3 and env.config.ctrl_dt > 0
    assert envs.model_digest(NAME) is not None   # a sweep notices an edited button.xml
    with pytest.raises(ValueError, match="valid keys"):
        envs.make(NAME, no_such_key=1)


def test_the_expert_presses_the_true_centre(presses, env):
    success, pressed, pose, first, target = presses["centre"]
    assert success.all(), f"expert success {success.mean():.0%}"
    assert pressed.min() >= env.config.press_depth
    assert first.max() < 40, f"steps to the press {first}"   # well inside 3 windows of 32
    # where the episode ends (a demo's last pose): press_depth into the cap, on its centre
    assert np.all(pose[:, 2] <= target[:, 2] - env.config.press_depth + 1e-4)
    assert np.all(np.abs(pose[:, :2] - target[:, :2]) < 0.002)


def test_a_press_within_the_cap_succeeds(presses):
    assert presses["6 mm off in x"][0].all()


@pytest.mark.parametrize("aim", ["1 cm off in +x", "1 cm off in -x", "1 cm off in +y", "1 cm off in -y"])
def test_a_press_1_cm_off_lands_on_the_panel(presses, aim):
    success, pressed, pose, _, target = presses[aim]
    assert not success.any(), f"{aim}: {success.mean():.0%} succeeded"
    assert pressed.max() < 5e-4, "the cap moved"
    # the tip rests on the panel, 5 mm below the cap's top: the panel, not the cap, stopped it
    np.testing.assert_allclose(pose[:, 2], target[:, 2] - 0.005, atol=1e-3)


@pytest.fixture(scope="module")
def resets():
    env = envs.make(NAME, target_noise=0.01)   # the sensor on, 64 x 64
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(7), N_FIT + N_TEST))
    obs = jax.vmap(lambda s: agents.sac_obs(env, s, with_image=False, time_aware=True))(states)
    f64 = lambda x: np.asarray(x, np.float64)
    return env, jax.device_get(states), f64(obs["state"]), f64(states.obs["target"] - states.info["target_true"])


def test_the_agent_state_at_reset_says_nothing_about_the_error(resets):
    _, _, state, error = resets
    assert np.all(error.std(0) > 0.008), "the noise is not drawn on every axis"
    r2 = heldout_r2(state, error)
    assert np.all(r2 < 0.05), f"held-out R^2 of the error from the agent's state {np.round(r2, 3)}"


def test_the_regression_finds_a_leak_where_there_is_one(resets):
    # the pose itself = observed target + start offset; the bounded panel height (+-2 cm) leaks z
    _, states, state, error = resets
    r2 = heldout_r2(np.concatenate([state, np.asarray(states.obs["pose"], np.float64)], axis=1), error)
    assert r2[2] > 0.15, f"the control regression missed the height leak, R^2 {np.round(r2, 3)}"


def test_the_wrist_image_tells_the_error(resets):
    # Locate the cap's top (the nearest surface) in each reset's depth image by pinhole geometry;
    # with the camera pose that gives the true target, so the observed one's error to < 1 mm.
    env, states, _, error = resets
    cam = env.camera
    depth = cam.near + np.asarray(states.obs["image"][:, 0], np.float64) * (cam.far - cam.near)   # (N, H, W)
    top = depth.reshape(len(depth), -1).min(1)
    mask = depth < top[:, None, None] + 0.002        # the cap stands 5 mm proud of the panel
    h, w = cam.shape
    col = (np.arange(w) + 0.5 - 0.5 * w) / cam.focal
    row = (0.5 * h - np.arange(h) - 0.5) / cam.focal
    n = mask.sum((1, 2))
    assert n.min() >= 4, "the cap is out of view in some resets"
    x = (mask * col[None, None, :]).sum((1, 2)) / n * top
    y = (mask * row[None, :, None]).sum((1, 2)) / n * top
    cam_pos = np.asarray(states.data.cam_xpos[:, cam.cam_id], np.float64)   # looks straight down
    seen = cam_pos + np.stack([x, y, -top], axis=1)
    estimate = np.asarray(states.obs["target"], np.float64) - seen
    rmse = np.sqrt(((estimate - error) ** 2).mean(0))
    assert np.all(rmse < 0.001), f"RMSE of the error read off the image (m) {rmse}, noise 0.01"


def test_train_py_runs_the_button_end_to_end(tmp_path):
    settings = dict(window=8, updates_per_iteration=1, warmup=0, buffer_capacity=256, chunk_iterations=1,
                    eval_every=4, eval_episodes=2, final_eval_episodes=2, checkpoint_every=4, episode_steps=32,
                    image_size=16, time_aware=False, cache_dir=str(tmp_path / "cache"),
                    **{"skill.n_demos": 4, "skill.max_iter": 30, "sac.batch_size": 8, "sac.latent_dim": 4,
                       "sac.hidden": "16,16", "sac.encoder_features": "4,4,4"})
    out = tmp_path / "run"
    argv = ["--env", NAME, "--steps", "8", "--num-envs", "2", "--out", str(out), "--no-progress"]
    for key, value in settings.items():
        argv += ["--set", f"{key}={value}"]
    assert train.main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env"] == NAME and summary["interactions"] == 8
    assert summary["paired"]["episodes"] == 2 and summary["final"]["trials"] == 2
