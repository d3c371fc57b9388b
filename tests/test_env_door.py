"""Door env: builds in C and MJX, deterministic, expert succeeds (and misses 1 cm off), only a grasped door succeeds, spring closes it, RGB sees the handle."""
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import handle_task_checks as checks
from envs.door import DoorEnv


@pytest.fixture(scope="module")
def door():
    return checks.compile_env(DoorEnv())


def test_registered_and_config_errors():
    assert isinstance(envs.make("door"), DoorEnv)
    with pytest.raises(ValueError, match="success_angle"):
        DoorEnv(success_angle=2.0)
    with pytest.raises(ValueError, match="door_stiffness"):
        DoorEnv(door_stiffness=-1.0)
    with pytest.raises(ValueError, match="seat_depth"):
        DoorEnv(seat_depth=-0.01)
    with pytest.raises(ValueError, match="lateral_gain"):
        DoorEnv(lateral_gain=0.5)
    with pytest.raises(ValueError, match="unknown config key"):
        DoorEnv(hinge_radius=0.2)


def test_spring_and_geometry_from_config():
    env = DoorEnv(door_stiffness=0.9, door_damping=0.3)
    hinge = env.mj_model.joint("hinge")
    assert env.mj_model.jnt_stiffness[hinge.id] == pytest.approx(0.9)
    assert env.mj_model.dof_damping[hinge.dofadr[0]] == pytest.approx(0.3)
    np.testing.assert_allclose(env.hinge_from_handle, [-0.17, 0.06], atol=1e-9)


def test_c_model_agrees(door):
    checks.check_c_model_agrees(door)


def test_structure_and_spec(door):
    checks.check_structure_and_spec(door)


def test_deterministic_and_vmapped(door):
    checks.check_deterministic(door)


def test_target_noise(door):
    checks.check_target_noise(door)


def test_expert_succeeds(door):
    succeeded = np.concatenate([checks.run_expert(door, seed, np.zeros(3), 150)[0] for seed in range(10, 15)])
    assert succeeded.mean() >= 0.95, succeeded


def test_expert_two_cm_short_fails(door):
    # aimed short along the approach: the post never reaches the beam between the pads, so no grasp
    succeeded, progress, grasped = checks.run_expert(door, 20, np.array([0.0, -0.02, 0.0]), 120)
    assert not succeeded.any() and not grasped.any()
    assert np.all(progress < 0.02), progress


@pytest.mark.parametrize("axis", [0, 2])
def test_expert_one_cm_off_misses_the_grasp(door, axis):
    # the mouth and the short post leave ~5 mm in x and ~4 mm in z: a 1 cm aim error (the target
    # noise) puts a pad's front or the stop on the handle instead, which pokes the door ajar ungrasped
    for sign in (1.0, -1.0):
        offset = np.zeros(3)
        offset[axis] = 0.01 * sign
        succeeded, progress, grasped = checks.run_expert(door, 22, offset, 150)
        assert not succeeded.any() and not grasped.any(), (offset, progress)
    # while 3 mm off still grasps and opens it
    offset = np.zeros(3)
    offset[axis] = 0.003
    succeeded, _, grasped = checks.run_expert(door, 22, offset, 150)
    assert succeeded.all() and grasped.all()


def test_success_needs_the_grasp(door):
    # a door pushed open by a poke (no grasp) is not a success; the same door held by its handle is
    state = door.reset(checks.keys(23))
    adr = door.env.progress_adr
    state = state.replace(data=state.data.replace(qpos=state.data.qpos.at[:, adr].set(1.0)))
    for held in (False, True):
        info = {**state.info, "grasped": jnp.full(checks.BATCH, held)}
        out = door.step(state.replace(info=info), jnp.zeros((checks.BATCH, 3)))
        assert np.all(np.asarray(out.metrics["progress"]) > door.env.config.success_angle)
        assert np.all(np.asarray(out.metrics["success"]) == float(held))
        assert np.all(np.asarray(out.terminated) == held) and not np.asarray(out.truncated).any()
        assert np.all((np.asarray(out.reward) > 0) == held)


def test_opening_arc_continues_the_approach(door):
    # push door: the handle swings away from the start (+y), so a first-order DS can represent the path
    state = door.reset(checks.keys(21))
    adr = door.env.progress_adr
    qpos = state.data.qpos.at[:, adr].set(door.env.config.success_angle)
    opened = state.replace(data=state.data.replace(qpos=qpos))
    handle = door.env.mj_model.site("handle").id
    moved = np.asarray(door.kinematic(opened).site_xpos[:, handle] - state.info["target_true"])
    start = np.asarray(state.obs["pose"] - state.info["target_true"])
    assert np.all(moved[:, 1] > 0.08) and np.all(start[:, 1] < -0.1), (moved, start)
    assert np.all(np.abs(moved[:, [0, 2]]) < 0.02), moved


def test_released_door_closes(door):
    state = door.reset(checks.keys(30))
    adr = door.env.progress_adr
    opened = jnp.array([0.3, 0.6, 0.9, 1.2])
    state = state.replace(data=state.data.replace(qpos=state.data.qpos.at[:, adr].set(opened)))
    angles = []
    for _ in range(45):  # 1.5 s
        state = door.step(state, jnp.zeros((checks.BATCH, 3)))
        angles.append(np.asarray(state.data.qpos[:, adr]))
    angles = np.array(angles)
    # the spring swings it shut (overdamped: monotone), and it stays inside its range
    assert np.all(angles[-1] < 0.03), angles[-1]
    assert np.all(np.diff(angles, axis=0) < 1e-3) and np.all(angles > -0.01)
    # the spring torque grows with the angle: the wider open, the more it closes in the first step
    first = opened - angles[0]
    assert np.all(first > 0) and np.all(np.diff(first) > 0)


def hovering(door, seed):
    """Reset states with the gripper hovering over the handle, where the expert aligns before descending."""
    state = door.reset(checks.keys(seed))
    return checks.gripper_at(state, state.info["target_true"] + jnp.array([0.0, 0.0, 0.06]))


def test_rgb_sees_handle(door):
    state = hovering(door, 40)
    rc = checks.check_sensor_sees_handle(door, state)
    rgb = np.asarray(door.image(state))[np.arange(checks.BATCH), :, rc[:, 0], rc[:, 1]]
    handle = door.env.mj_model.geom("handle").rgba[:3]
    # shading only scales the colour: the pixel keeps the handle's hue (red, not the brown door)
    assert np.all(rgb[:, 0] > 0.3) and np.all(rgb[:, 1:] < 0.3 * rgb[:, :1]), rgb
    np.testing.assert_allclose(rgb / rgb[:, :1], np.tile(handle / handle[0], (checks.BATCH, 1)), atol=1e-5)


def test_moving_door_moves_rgb(door):
    checks.check_moving_target_moves_image(door, hovering(door, 41))


def test_no_leakage(door):
    checks.check_no_leakage(door)


def test_nan_ends_episode(door):
    checks.check_nan_ends_episode(door)
