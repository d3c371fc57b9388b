"""Lever env: builds in C and MJX, deterministic, expert succeeds, physics and depth sensor behave."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import handle_task_checks as checks
from envs import camera
from envs.base import take
from envs.expert_demos import collect_demos
from envs.lever import LeverConfig, LeverEnv
from sacgmm_jax.refine.trainer import TrainConfig


@pytest.fixture(scope="module")
def lever():
    return checks.compile_env(LeverEnv())


def test_registered_and_config_errors():
    assert isinstance(envs.make("lever"), LeverEnv)
    with pytest.raises(ValueError, match="lever_fricton"):
        LeverEnv(lever_fricton=1.0)
    with pytest.raises(ValueError, match="success_slide"):
        LeverEnv(success_slide=0.07)  # beyond the 60 mm track
    with pytest.raises(ValueError, match="object_x_range"):
        LeverEnv(object_x_range=(0.1, -0.1))
    with pytest.raises(ValueError, match="camera_fovy"):
        LeverEnv(camera_fovy=180.0)
    with pytest.raises(ValueError, match="peg has none"):
        TrainConfig(env="peg", camera_fovy=25.0)
    assert TrainConfig(env="lever", camera_fovy=25.0).env_overrides()["camera_fovy"] == 25.0


def test_c_model_agrees(lever):
    checks.check_c_model_agrees(lever)


def test_structure_and_spec(lever):
    checks.check_structure_and_spec(lever)


def test_action_shape_error(lever):
    state = take(lever.reset(checks.keys(0)), 0)
    with pytest.raises(ValueError, match=r"\(3,\)"):
        lever.env.step(state, jnp.zeros(4))


def test_deterministic_and_vmapped(lever):
    checks.check_deterministic(lever)


def test_target_noise(lever):
    checks.check_target_noise(lever)


def test_expert_succeeds(lever):
    succeeded = np.concatenate([checks.run_expert(lever, seed, np.zeros(3), 150)[0] for seed in range(10, 15)])
    assert succeeded.mean() >= 0.95, succeeded


def test_expert_two_cm_off_fails(lever):
    # off across the track: the beam between the pads misses the post, so the grasp never closes,
    # the expert (who pulls only once grasped) never pulls, and the lever stays
    succeeded, progress, grasped = checks.run_expert(lever, 20, np.array([0.0, 0.02, 0.0]), 120)
    assert not succeeded.any() and not grasped.any()
    assert np.all(progress < 0.005), progress


def test_ungrasped_lever_does_not_slide(lever):
    # kick the lever along its track with the gripper away: joint friction stops it within mm
    state = lever.reset(checks.keys(30))
    adr = lever.env.progress_adr
    qvel = state.data.qvel.at[:, adr].set(jnp.array([0.0, 0.05, 0.1, 0.2]))
    state = state.replace(data=state.data.replace(qvel=qvel))
    for _ in range(30):
        state = lever.step(state, jnp.zeros((checks.BATCH, 3)))
    slide = np.asarray(state.data.qpos[:, adr])
    assert np.all(slide < 0.01) and slide[0] == pytest.approx(0.0, abs=1e-4), slide
    assert not np.any(np.asarray(state.info["grasped"]))


def test_depth_sees_lever(lever):
    checks.check_sensor_sees_handle(lever, lever.reset(checks.keys(40)))


def test_moving_lever_moves_depth(lever):
    # from above, a base lowered 17 mm (its top 3 mm over the table) leaves the handle, a disk of ~3
    # pixels, and the light to change: 13 pixels in the first of these resets
    checks.check_moving_target_moves_image(lever, lever.reset(checks.keys(41)), min_changed=10)


def test_robot_mounted_camera_sees_the_observation_error(lever):
    """On the robot's base, which the episode places by the observed handle, the camera sees the
    lever at the same place in the view when object and observation move together, and off it
    when only the observation does; the world-fixed camera the other way round."""
    robot = checks.compile_env(LeverEnv(camera_mount="robot"))
    state = lever.reset(checks.keys(70))

    def observed_off(s, delta):
        return s.replace(info={**s.info, "target_obs": s.info["target_obs"] + jnp.asarray(delta, jnp.float32)})

    def changed(c, a, b):
        return (np.abs(np.asarray(c.image(a)) - np.asarray(c.image(b))) > 0.01).reshape(checks.BATCH, -1).sum(-1)

    move = np.array([0.02, 0.0, 0.0])   # the object, its observation and the robot's start together
    both = observed_off(checks.gripper_at(checks.shift_object(lever, state, move), state.data.qpos[:, 0:3] + move), move)
    assert np.all(changed(robot, state, both) == 0) and np.all(changed(lever, state, both) >= 10)
    seen_off = observed_off(state, [0.0, 0.01, 0.0])   # the same scene, observed 1 cm off across the track
    assert np.all(changed(robot, state, seen_off) >= 5) and np.all(changed(lever, state, seen_off) == 0)
    # the lever is in the robot's view, where the observed handle would be with no error
    rc, _ = jax.vmap(lambda d, p: camera.project(robot.env.camera, d, p))(
        robot.kinematic(state), state.info["target_true"])
    assert np.all((np.asarray(rc) > 8) & (np.asarray(rc) < 56)), rc
    with pytest.raises(ValueError, match="camera_mount"):
        LeverEnv(camera_mount="wrist")
    with pytest.raises(ValueError, match="peg has none to move"):
        TrainConfig(env="peg", camera_mount="robot")
    assert TrainConfig(env="lever", camera_mount="robot").env_overrides()["camera_mount"] == "robot"


def test_no_leakage(lever):
    checks.check_no_leakage(lever)


def test_sensor_off_gives_zeros(lever):
    state = lever.reset(checks.keys(0))
    off = LeverEnv(sensor=False)
    image = jax.vmap(off.sensor_image)(state)
    assert image.shape == (checks.BATCH, 1, 64, 64) and not np.any(np.asarray(image))
    assert np.any(np.asarray(state.obs["image"]) < 1)  # while the default sensor sees something


def test_collect_demos(lever):
    demos = collect_demos(lever.env, jax.random.key(50), n=4, batch=checks.BATCH)
    assert demos["pose"].shape[0] == 4 and np.all(demos["length"] > 10)
    # each demo ends past the true handle along the track (the slide pushed it to the end stop)
    end = demos["pose"][np.arange(4), demos["length"] - 1]
    assert np.all(end[:, 0] - demos["target"][:, 0] > LeverConfig().success_slide - 0.01)


def test_dense_reward_shapes_reach_grasp_and_slide(lever):
    state = take(lever.reset(checks.keys(60)), 0)
    dense = LeverEnv(reward="dense")
    dist = float(np.linalg.norm(state.data.site_xpos[dense._handle] - state.data.qpos[:3]))
    reach = 0.25 * (1 - np.tanh(10 * dist))
    assert float(dense._reward(state.data, state.info, jnp.array(False))) == pytest.approx(reach, abs=1e-6)
    slid = state.data.replace(qpos=state.data.qpos.at[dense.progress_adr].set(0.025))  # half way
    grasped = {**state.info, "grasped": jnp.array(True)}
    assert float(dense._reward(slid, grasped, jnp.array(True))) == pytest.approx(reach + 0.25 + 0.25 + 1.0, abs=1e-6)
    assert float(lever.env._reward(slid, grasped, jnp.array(False))) == 0.0  # sparse default


def test_nan_ends_episode(lever):
    checks.check_nan_ends_episode(lever)


def test_only_an_accurate_grasp_succeeds(lever):
    # the expert aimed 20 mm below the grip point still grasps the post (the beam crosses it) and
    # slides the lever to the end stop, but 20 mm off in height is past grip_tolerance's 15 mm:
    # the episode ends there, failed; 10 mm below is within it
    low, progress, grasped = checks.run_expert(lever, 70, np.array([0.0, 0.0, -0.02]), 150)
    assert grasped.all() and np.all(progress >= LeverConfig().success_slide), (grasped, progress)
    assert not low.any()
    near, _, _ = checks.run_expert(lever, 70, np.array([0.0, 0.0, -0.01]), 150)
    assert near.all()
    with pytest.raises(ValueError, match="grip_tolerance"):
        LeverEnv(grip_tolerance=(0.008, 0.0))
