"""Peg-insertion env: structure, physics (expert in C MuJoCo and MJX), tactile, leakage, NaN, demos.

One jitted batch-4 reset and one jitted batch-4 expert step are shared by the module; the
expert-success statistics run in C MuJoCo on the same model with the same control law.
"""
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import envs
from envs import expert
from envs.base import ASSETS, take
from envs.expert_demos import collect_demos, load_demos, save_demos

B = 4


@pytest.fixture(scope="module")
def env():
    return envs.make("peg")


@pytest.fixture(scope="module")
def fns(env):
    """Batched reset, step and image. The step's policy is the expert aimed at `aim`, or where
    `press`, a plain move straight toward `aim` (no align-then-descend), used to push on the rim."""
    cfg = env.config

    def policy(s, aim, press):
        straight = expert.move_toward(s.obs["pose"], aim, cfg.expert_gain, cfg.max_speed)
        return jnp.where(press, straight, env.expert_action(s, aim))

    reset = jax.jit(jax.vmap(env.reset))
    step = jax.jit(jax.vmap(lambda s, aim, press: env.step(s, policy(s, aim, press))))
    image = jax.jit(jax.vmap(env.sensor_image))
    return reset, lambda s, aim, press=jnp.zeros(B, bool): step(s, aim, press), image


@pytest.fixture(scope="module")
def states(fns):
    return fns[0](jax.random.split(jax.random.key(0), B))


def _rollout(step, state, aim, n, press=jnp.zeros(B, bool)):
    out = [state]
    for _ in range(n):
        out.append(step(out[-1], aim, press))
    return out


def _leaves(state):
    """All arrays of a state as numpy, PRNG keys as their raw data."""
    keyless = state.replace(key=jax.random.key_data(state.key))
    return [np.asarray(x) for x in jax.tree.leaves(keyless)]


def test_builds_in_c_and_mjx(env):
    m = mujoco.MjModel.from_xml_path(str(ASSETS / "peg.xml"))
    d = mujoco.MjData(m)
    for _ in range(10):
        mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos))
    assert isinstance(env.mjx_model, mjx.Model) and env.mj_model.nu == 3
    assert env.contact_slots <= 24  # 4 box walls x 4 + 4 capsule beads x 2


def test_structure_shapes_and_vmap(env, fns, states):
    spec = env.observation_spec()
    one = take(states, 0)
    stepped = take(fns[1](states, states.info["target_true"]), 0)
    assert jax.tree.structure(one) == jax.tree.structure(stepped)
    for k, s in spec.items():
        assert states.obs[k].shape == (B, *s.shape) and states.obs[k].dtype == s.dtype
    assert spec["image"].shape == (6, 64, 64)
    assert states.reward.dtype == jnp.float32 and states.terminated.shape == (B,)
    # every env of the batch gets its own board position and start pose
    assert len({tuple(np.round(t, 6)) for t in np.asarray(states.info["target_true"])}) == B
    assert len({tuple(np.round(p, 6)) for p in np.asarray(states.obs["pose"])}) == B


def test_same_key_same_rollout(fns):
    reset, step, _ = fns
    a = reset(jax.random.split(jax.random.key(3), B))
    b = reset(jax.random.split(jax.random.key(3), B))
    c = reset(jax.random.split(jax.random.key(4), B))
    ra = _rollout(step, a, a.obs["target"], 3)[-1]
    rb = _rollout(step, b, b.obs["target"], 3)[-1]
    for x, y in zip(_leaves(ra), _leaves(rb)):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(np.asarray(a.obs["pose"]), np.asarray(c.obs["pose"]))


def test_observed_target_is_noisy(env, states):
    err = np.asarray(states.obs["target"] - states.info["target_true"])
    assert np.all(np.abs(err) > 0) and np.all(np.abs(err) < 5 * env.config.target_noise)
    assert 0.3 * env.config.target_noise < err.std() < 3 * env.config.target_noise


def test_no_leak_of_true_target(env, fns, states):
    """Moving the board (true target) with the observed target fixed changes no observation."""
    _, step, _ = fns
    moved_target = states.info["target_true"] + jnp.array([0.03, -0.02, 0.0])
    moved = states.replace(
        data=states.data.replace(mocap_pos=moved_target[:, None, :]),
        info={**states.info, "target_true": moved_target},
    )
    aim = states.obs["target"] + jnp.array([0.0, 0.0, 0.05])  # stays in free space
    ra = _rollout(step, states, aim, 3)[-1]
    rb = _rollout(step, moved, aim, 3)[-1]
    for k in ("pose", "target"):
        np.testing.assert_array_equal(ra.obs[k], rb.obs[k])
    np.testing.assert_array_equal(ra.reward, rb.reward)
    assert not np.allclose(ra.metrics["distance"], rb.metrics["distance"])  # the change is real


def test_nan_state_ends_as_failure(fns, states):
    _, step, image = fns
    bad = states.replace(data=states.data.replace(qpos=states.data.qpos.at[:, 0].set(jnp.nan)))
    out = step(bad, states.obs["target"])
    assert np.all(out.terminated) and not np.any(out.truncated)
    assert np.all(out.metrics["success"] == 0) and np.all(out.metrics["lost"] == 0)
    np.testing.assert_array_equal(out.obs["pose"], states.obs["pose"])  # last finite pose kept
    for x in (out.reward, out.metrics["distance"], image(out)):
        assert np.all(np.isfinite(np.asarray(x)))
    nan_action = step(states, jnp.full((B, 3), jnp.nan))  # the expert aimed at NaN acts NaN
    assert np.all(nan_action.terminated) and np.all(nan_action.metrics["success"] == 0)
    assert np.all(np.isfinite(np.asarray(nan_action.obs["pose"])))


def test_reward_sparse_and_dense(env):
    tip, target = jnp.array([0.0, 0.0, 0.05]), jnp.array([0.0, 0.03, 0.09])
    assert env.reward(tip, target, jnp.array(False)) == 0.0
    assert env.reward(tip, target, jnp.array(True)) == env.config.success_reward
    dense = envs.make("peg", reward="dense", sensor=False)
    np.testing.assert_allclose(dense.reward(tip, target, jnp.array(False)), -0.05, rtol=1e-6)
    np.testing.assert_allclose(dense.reward(tip, target, jnp.array(True)), 1.0 - 0.05, rtol=1e-6)


def test_bad_action_or_target_shape(env, states):
    one = take(states, 0)
    with pytest.raises(ValueError, match=r"action must have shape \(3,\).*got \(4, 3\)"):
        env.step(one, jnp.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"target must have shape \(3,\).*got \(2,\)"):
        env.expert_action(one, jnp.zeros(2))


def test_config_errors():
    with pytest.raises(ValueError, match="unknown config key.*'clearence'.*valid keys.*'clearance'"):
        envs.make("peg", clearence=0.001)
    with pytest.raises(ValueError, match="clearance"):
        envs.make("peg", clearance=-0.001)
    with pytest.raises(ValueError, match="success_depth"):
        envs.make("peg", success_depth=0.5)
    with pytest.raises(ValueError, match=r"board_slope must be in \[0, 0.3\] rad, got 0.5"):
        envs.make("peg", board_slope=0.5)


def test_board_top_rises_away_from_the_hole(env):
    """The board's top, found by a ray from above, rises by tan(board_slope) per metre away from
    the hole on all four sides, from the rim's height at the hole's edge."""
    m = env.mj_model
    d = mujoco.MjData(m)
    d.mocap_pos[0] = [0.0, 0.0, env.crest_z]
    mujoco.mj_forward(m, d)
    h, r, a = 0.025 + env.config.clearance, env.config.rim_radius, env.config.board_slope
    board = np.array([0, 0, 1, 0, 0, 0], np.uint8)   # the board's geom group
    for direction in ([1, 0], [-1, 0], [0, 1], [0, -1]):
        heights = []
        for dist in (0.05, 0.07, 0.09):
            xy = dist * np.array(direction, float)
            geomid = np.array([-1], np.int32)
            depth = mujoco.mj_ray(m, d, np.array([*xy, env.crest_z + 0.1]), np.array([0.0, 0.0, -1.0]), board, 1, -1,
                                  geomid)
            heights.append(0.1 - depth)   # above the rim's crest
        expected = -r + np.tan(a) * (np.array([0.05, 0.07, 0.09]) - h)
        np.testing.assert_allclose(heights, expected, atol=2e-4, err_msg=str(direction))


# --- physics: the scripted expert, in C MuJoCo on the same model ---------------------------


@pytest.fixture(scope="module")
def c_policy(env):
    """`c_policy(aim)` is the env's expert as a C-rollout policy pose -> velocity aimed at `aim`."""
    cfg = env.config
    fn = functools.partial(
        expert.align_then_descend, hover=cfg.expert_hover, depth=cfg.expert_depth,
        align_tol=cfg.expert_align_tol, gain=cfg.expert_gain, max_speed=cfg.max_speed,
    )
    jitted = jax.jit(lambda p, a: fn(p.astype(jnp.float32), a.astype(jnp.float32)))
    return lambda aim: functools.partial(jitted, a=aim)


@pytest.fixture(scope="module")
def c_starts(fns):
    """20 reset states (board and start randomised) from the MJX reset, as single states."""
    batches = [fns[0](jax.random.split(k, B)) for k in jax.random.split(jax.random.key(7), 5)]
    return [take(b, i) for b in batches for i in range(B)]


def test_expert_with_true_target_succeeds_in_c(env, c_policy, c_starts):
    results = [
        env.c_episode(
            mjx.get_data(env.mj_model, s.data), np.asarray(s.info["target_true"]), c_policy(s.info["target_true"])
        )
        for s in c_starts
    ]
    assert sum(r[0] for r in results) >= 19, results


def test_expert_two_cm_off_fails_in_c(env, c_policy, c_starts):
    for i, s in enumerate(c_starts[:4]):
        target = np.asarray(s.info["target_true"])
        off = 0.02 * np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]][i])
        success, steps = env.c_episode(mjx.get_data(env.mj_model, s.data), target, c_policy(target + off))
        assert not success and steps == env.config.episode_steps  # jammed, neither inserted nor lost


def test_mjx_expert_matches_c(env, fns, states, c_policy):
    """The MJX rollout of the same episodes succeeds like the C one, within a few steps."""
    _, step, _ = fns
    s, done_at = states, np.full(B, -1)
    for t in range(60):
        s = step(s, s.info["target_true"])
        newly = np.asarray(s.metrics["success"] > 0) & (done_at < 0)
        done_at[newly] = t + 1
    assert np.all(done_at > 0), done_at
    for i in range(B):
        one = take(states, i)
        target = np.asarray(one.info["target_true"])
        success, steps = env.c_episode(mjx.get_data(env.mj_model, one.data), target, c_policy(target))
        assert success and abs(steps - done_at[i]) <= 2


# --- tactile --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def contact_rollout(fns, states):
    """Env 0: the expert inserts. Envs 1-3: pushed down 15 mm to +x, -x and +y of the hole."""
    _, step, _ = fns
    offsets = jnp.array([[0.0, 0.0, 0.0], [0.015, 0.0, -0.03], [-0.015, 0.0, -0.03], [0.0, 0.015, -0.03]])
    press = jnp.array([False, True, True, True])
    return _rollout(step, states, states.info["target_true"] + offsets, 70, press)


def _in_contact(env, state):
    """(B,) whether each env's peg penetrates the board, by C MuJoCo's collision of the same
    positions (the same test for MJX's JAX and Warp implementations, whose contact buffers differ)."""
    out = []
    for d in mjx.get_data(env.mj_model, state.data):
        mujoco.mj_forward(env.mj_model, d)
        out.append(d.ncon > 0 and d.contact.dist.min() < 0)
    return np.array(out)


def test_tactile_blank_in_free_space(env, fns, states, contact_rollout):
    """Until the first contact, while the gripper accelerates, cruises and brakes: pressure and
    shear within 0.2 mm of none (the peg lags in its mount while the gripper accelerates, as a
    held object drags a real gel; a jam moves it by millimetres)."""
    image, blank = fns[2], env.sensor.blank
    assert blank.shape == (6, 64, 64) and np.all(np.abs(np.asarray(states.obs["image"]) - blank) < 1e-5)
    touched, free = np.zeros(B, bool), 0
    for s in contact_rollout[1:30]:
        touched |= _in_contact(env, s)
        img = np.asarray(image(s))
        assert np.all(img[~touched][:, :2] < 0.2e-3 / env.sensor.scale)
        assert np.all(np.abs(img[~touched][:, 2:] - 0.5) < 0.2e-3 / (2 * env.sensor.shear_scale))
        free += (~touched).sum()
    assert free >= 40


def test_tactile_sees_rim_contact_and_its_side(fns, contact_rollout):
    assert np.asarray(contact_rollout[-1].metrics["success"]).tolist() == [1, 0, 0, 0]
    img = np.mean([np.asarray(fns[2](s)) for s in contact_rollout[-20::5]], axis=0)
    assert img.min() >= 0 and img.max() <= 1
    press = img[:, :2]
    for k in (1, 2, 3):  # jammed on the rim
        assert (press[k] > 0.25).sum() > 100
    # the +x and -x pushes are mirror images of each other along the pad's x axis, in pressure
    # and in shear (the lateral drag and the pivot change sign)
    differ, mirrored = np.abs(press[1] - press[2]).mean(), np.abs(press[1] - press[2][..., ::-1]).mean()
    assert differ > 0.02 and differ > 2 * mirrored
    shear_u = img[:, [2, 4]] - 0.5
    assert np.sign(shear_u[1].mean()) == -np.sign(shear_u[2].mean()) and abs(shear_u[1].mean()) > 0.02
    # the +y push moves the peg toward one pad: that pad is pressed, the other relieved, so the
    # two channels differ (an absolute-difference image showed both alike and hid the side)
    pressed = press[3].reshape(2, -1).sum(-1)
    assert pressed.max() > 2 * pressed.min(), pressed


def _pivot_from_shear(env, img):
    """The in-plane rotation (rad) of a rigid motion fitted to pad 0's shear field: du = t_u - w v,
    dv = t_v + w u over the taxels that held the peg at grasp time and are not clipped."""
    sensor = env.sensor
    held = ~np.isnan(sensor.contact[0, :, 0])
    u, v = (sensor.origins[0] @ sensor.axes[0].T).T
    du, dv = ((img[2:4].reshape(2, -1) - 0.5) * 2 * sensor.shear_scale)
    ok = held & (np.abs(du) < 0.99 * sensor.shear_scale) & (np.abs(dv) < 0.99 * sensor.shear_scale)
    one, zero = np.ones(ok.sum()), np.zeros(ok.sum())
    a = np.block([[one[:, None], zero[:, None], -v[ok][:, None]], [zero[:, None], one[:, None], u[ok][:, None]]])
    return np.linalg.lstsq(a, np.concatenate([du[ok], dv[ok]]), rcond=None)[0][2]


def test_tactile_shear_shows_the_size_of_the_error(env, fns, states):
    """Jammed on the rim 10 and 20 mm off in x (the same side), the peg pivots the opposite way
    in the pads (the rim's push has a moment arm that changes with the offset): the shear field's
    fitted rotation follows the mount's, so the image carries the size of the error."""
    _, step, image = fns
    offsets = jnp.array([[0.010, 0.0, -0.03], [0.020, 0.0, -0.03], [-0.010, 0.0, -0.03], [-0.020, 0.0, -0.03]])
    s = _rollout(step, states, states.info["target_true"] + offsets, 90, jnp.ones(B, bool))[-1]
    assert not np.any(np.asarray(s.metrics["success"]))
    img = np.asarray(image(s))
    fitted = np.array([_pivot_from_shear(env, img[k]) for k in range(B)])
    mount = np.asarray(s.data.qpos[:, env.mount_qpos[4]])                 # ry: about the pads' normal
    assert np.all(np.abs(mount) > 0.005), mount
    assert np.sign(mount[0]) != np.sign(mount[1]) and np.sign(mount[2]) != np.sign(mount[3]), mount
    np.testing.assert_allclose(np.abs(fitted), np.abs(mount), rtol=0.25, atol=0.003)
    agree = np.sign(fitted) == np.sign(mount)   # one sign convention for all four (pad 0's normal)
    assert agree.all() or not agree.any(), (fitted, mount)


def test_peg_pressed_onto_the_board_lies_along_its_slope(env, fns, states):
    """Pressed onto the board 60 mm off the hole (its whole face beyond the rim), the peg tilts in
    its grasp as far as the board slopes, about the axis and with the sign that tell which side of
    the hole it is on (on a flat board it would rest level, 0 whatever the side)."""
    _, step, image = fns
    offsets = jnp.array([[0.06, 0.0, -0.03], [-0.06, 0.0, -0.03], [0.0, 0.06, -0.03], [0.0, -0.06, -0.03]])
    s = _rollout(step, states, states.info["target_true"] + offsets, 90, jnp.ones(B, bool))[-1]
    mount = np.asarray(s.data.qpos[:, env.mount_qpos])
    tilt = np.array([mount[0, 4], mount[1, 4], mount[2, 3], mount[3, 3]])   # ry for x offsets, rx for y
    assert not np.any(np.asarray(s.metrics["lost"])), mount
    slope = env.config.board_slope
    np.testing.assert_allclose(np.abs(tilt), slope, rtol=0.25)
    assert np.sign(tilt).tolist() == [-1, 1, 1, -1], tilt
    img = np.asarray(image(s))
    assert np.abs(img[0] - img[1]).max() > 0.1 and np.abs(img[2] - img[3]).max() > 0.1


def test_image_every_refreshes_on_schedule(contact_rollout):
    """With image_every=2, step recomputes obs["image"] on even steps only."""
    env2 = envs.make("peg", image_every=2)
    jammed = take(contact_rollout[-1], 1)  # step 70, pushing on the rim
    stale = jammed.replace(obs={**jammed.obs, "image": jnp.zeros_like(jammed.obs["image"])})
    step = jax.jit(lambda s: env2.step(s, jnp.array([0.0, 0.0, -0.05])))
    odd = step(stale)
    even = step(odd)
    assert int(odd.info["step"]) == 71 and not np.any(np.asarray(odd.obs["image"]))  # still the stale zeros
    np.testing.assert_allclose(even.obs["image"], env2.sensor_image(even), atol=1e-6)  # jit vs eager: 1 ulp
    assert np.any(np.asarray(even.obs["image"]) > 0.5)


def test_sensor_off_gives_zeros(states):
    off = envs.make("peg", sensor=False)
    img = off.sensor_image(take(states, 0))
    assert img.shape == (6, 64, 64) and not np.any(np.asarray(img))


# --- demos ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def demo_env():
    return envs.make("peg", episode_steps=60)


def test_collect_demos_deterministic_successful_roundtrip(demo_env, tmp_path):
    a = collect_demos(demo_env, jax.random.key(11), n=3, batch=4)
    b = collect_demos(demo_env, jax.random.key(11), n=3, batch=4)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert a["pose"].shape == (3, a["length"].max(), 3) and a["target"].shape == (3, 3)
    cfg = demo_env.config
    for i in range(3):
        n = a["length"][i]
        last = a["pose"][i, n - 1]
        # ends inserted: over the true hole, at or past the success depth (pose is the nominal tip)
        assert np.all(np.abs(last[:2] - a["target"][i, :2]) < cfg.clearance)
        assert last[2] <= a["target"][i, 2] - cfg.success_depth + 2e-3
        finite_diff = np.diff(a["pose"][i, :n], axis=0) / cfg.ctrl_dt
        np.testing.assert_allclose(a["velocity"][i, : n - 1], finite_diff, rtol=1e-5)
        assert np.all(a["velocity"][i, n - 1 :] == 0) and np.all(a["pose"][i, n:] == last)
    save_demos(tmp_path / "d.npz", a)
    c = load_demos(tmp_path / "d.npz")
    for k in a:
        np.testing.assert_array_equal(a[k], c[k])
    with pytest.raises(ValueError, match="length"):
        save_demos(tmp_path / "bad.npz", {k: v for k, v in a.items() if k != "length"})
