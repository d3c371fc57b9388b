"""SAC: the tanh-Gaussian density, loss pieces, determinism, vmap, images, and learning Pendulum."""
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import norm

from envs.pendulum import Pendulum, angle_normalize
from sacgmm_jax.rl import losses, networks, replay, sac, single_env_loop as sac_loop
from sacgmm_jax._compat import enable_x64

# The SAC of the paper's code, which these tests were written against (sac.SacConfig's defaults
# are the repo's agents').
PAPER_SAC = dict(latent_dim=50, init_alpha=1.0, ae_lr=3e-5, critic_layer_norm=False, normalize_state=False)
SMALL = sac.SacConfig(hidden=(64, 64), batch_size=32, **PAPER_SAC)
STATE_SPEC = {"state": jax.ShapeDtypeStruct((3,), jnp.float32)}


def random_transitions(key, n, obs_spec, action_dim):
    """n random transitions (leading axis n), images in [0, 1]."""
    keys = iter(jax.random.split(key, 8))

    def obs():
        o = {"state": jax.random.normal(next(keys), (n,) + obs_spec["state"].shape)}
        if "image" in obs_spec:
            o["image"] = jax.random.uniform(next(keys), (n,) + obs_spec["image"].shape)
        return o

    return replay.Transition(
        obs=obs(),
        action=jax.random.uniform(next(keys), (n, action_dim), minval=-1, maxval=1),
        reward=jax.random.normal(next(keys), (n,)),
        next_obs=obs(),
        terminated=jax.random.bernoulli(next(keys), 0.1, (n,)),
        truncated=jnp.zeros((n,), bool),
    )


def blobs(key, n, size, spread, width):
    """(centres (n, 2) uniform in [-spread, spread], images (n, size, size)): a Gaussian blob of
    squared width `width` at each centre on a [-1, 1]^2 grid, what an autoencoder learns quickly."""
    centres = jax.random.uniform(key, (n, 2), minval=-spread, maxval=spread)
    grid = jnp.linspace(-1, 1, size)
    return centres, jnp.exp(-((grid[None, :, None] - centres[:, 0, None, None]) ** 2
                              + (grid[None, None, :] - centres[:, 1, None, None]) ** 2) / width)


# --- tanh-squashed Gaussian -------------------------------------------------------------


def test_tanh_gaussian_log_prob_matches_change_of_variables():
    with enable_x64(True):
        key = jax.random.key(0)
        mean = jax.random.normal(key, (6, 3), jnp.float64)
        log_std = jax.random.uniform(jax.random.key(1), (6, 3), jnp.float64, -2.0, 1.0)
        u = mean + jnp.exp(log_std) * jax.random.normal(jax.random.key(2), (6, 3), jnp.float64)
        ours = networks.tanh_gaussian_log_prob(u, mean, log_std)
        # Density of a = tanh(u): log N(u) - log |det d tanh / du|, Jacobian taken numerically by autodiff.
        jac = jax.vmap(jax.jacfwd(jnp.tanh))(u)
        log_det = jnp.linalg.slogdet(jac)[1]
        ref = norm.logpdf(np.asarray(u), np.asarray(mean), np.exp(np.asarray(log_std))).sum(-1) - np.asarray(log_det)
        np.testing.assert_allclose(np.asarray(ours), ref, rtol=1e-10, atol=1e-10)
        # Far in the tail the stable form stays finite where log(1 - tanh^2) underflows.
        tail = networks.tanh_gaussian_log_prob(jnp.array([[30.0]]), jnp.array([[30.0]]), jnp.array([[0.0]]))
        np.testing.assert_allclose(float(tail[0]), -0.5 * np.log(2 * np.pi) - 2 * (np.log(2) - 30 - np.log1p(np.exp(-60))))


def test_sample_is_in_range_and_consistent():
    mean, log_std = jnp.zeros((1000, 2)), jnp.full((1000, 2), 0.5)
    a, logp = networks.sample_tanh_gaussian(jax.random.key(0), mean, log_std)
    assert np.all(np.abs(np.asarray(a)) < 1.0)
    u = jnp.arctanh(jnp.clip(a, -1 + 1e-6, 1 - 1e-6))
    np.testing.assert_allclose(logp, networks.tanh_gaussian_log_prob(u, mean, log_std), rtol=1e-3, atol=1e-3)


# --- loss pieces ------------------------------------------------------------------------


def test_polyak_update():
    target = {"a": jnp.array([0.0, 2.0]), "b": {"c": jnp.array(4.0)}}
    online = {"a": jnp.array([1.0, 0.0]), "b": {"c": jnp.array(0.0)}}
    new = losses.polyak(target, online, 0.25)
    np.testing.assert_allclose(new["a"], [0.25, 1.5])
    np.testing.assert_allclose(new["b"]["c"], 3.0)


def test_td_target_terminated_vs_truncated():
    reward = jnp.array([1.0, 1.0, 1.0])
    terminated = jnp.array([False, True, False])
    next_q = jnp.array([10.0, 10.0, 10.0])
    next_logp = jnp.array([-2.0, -2.0, -2.0])
    y = losses.td_target(reward, terminated, next_q, next_logp, alpha=0.5, gamma=0.9)
    # Not done and truncated-only both bootstrap: 1 + 0.9 * (10 + 0.5 * 2) = 10.9; terminated: 1.
    np.testing.assert_allclose(y, [10.9, 1.0, 10.9], rtol=1e-6)


def test_alpha_loss_gradient_direction():
    grad = jax.grad(sac.alpha_loss)
    low_entropy_logp = jnp.full((8,), 3.0)    # entropy -3, below target -1
    high_entropy_logp = jnp.full((8,), -3.0)  # entropy 3, above target -1
    assert float(grad(jnp.array(0.0), low_entropy_logp, -1.0)) < 0   # descent raises alpha
    assert float(grad(jnp.array(0.0), high_entropy_logp, -1.0)) > 0  # descent lowers alpha


@pytest.mark.parametrize("target_entropy,rises", [(5.0, True), (-50.0, False)])
def test_update_moves_alpha_towards_target_entropy(target_entropy, rises):
    # A 1-D tanh-Gaussian has entropy below log 2 < 5 and far above -50.
    config = sac.SacConfig(hidden=(16,), batch_size=16, target_entropy=target_entropy, alpha_lr=1e-2, **PAPER_SAC)
    state = sac.init(jax.random.key(0), config, STATE_SPEC, 1)
    batch = random_transitions(jax.random.key(1), 16, STATE_SPEC, 1)
    step = jax.jit(sac.update)
    for i in range(3):
        state, m = step(state, batch, jax.random.key(i))
    alpha = float(jnp.exp(state.log_alpha))
    assert (alpha > 1.0) if rises else (alpha < 1.0)


# --- whole updates ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def filled_buffer():
    items = random_transitions(jax.random.key(7), 200, STATE_SPEC, 2)
    return replay.add(replay.init(256, replay.transition_spec(STATE_SPEC, 2)), items)


@pytest.fixture(scope="module")
def train_steps():
    return jax.jit(functools.partial(sac.update_from_buffer, n_updates=5))


def _run(key, buffer, train_steps):
    state = sac.init(key, SMALL, STATE_SPEC, 2)
    return train_steps(state, buffer, jax.random.fold_in(key, 1))


def test_layer_norm_critic_stays_bounded_far_from_the_data():
    """A LayerNorm critic's Q is bounded however far the input lies (what keeps it from running
    away on unseen actions); a plain critic's grows with the input. Copies stay independent."""
    from sacgmm_jax.rl.networks import TwinCritic

    s, a = jax.random.normal(jax.random.key(0), (5, 4)), jax.random.normal(jax.random.key(1), (5, 2))
    for layer_norm in (True, False):
        critic = TwinCritic(hidden=(32, 32), layer_norm=layer_norm)
        params = critic.init(jax.random.key(2), s, a)
        near = np.abs(np.asarray(critic.apply(params, s, a)))
        far = np.abs(np.asarray(critic.apply(params, 1e4 * s, 1e4 * a)))
        assert near.shape == (2, 5) and not np.allclose(near[0], near[1])
        if layer_norm:
            assert far.max() < 10 * near.max() + 10
        else:
            assert far.max() > 100 * near.max()


def test_same_seed_same_parameters(filled_buffer, train_steps):
    (s1, m1), (s2, _) = _run(jax.random.key(3), filled_buffer, train_steps), _run(jax.random.key(3), filled_buffer, train_steps)
    jax.tree.map(np.testing.assert_array_equal, s1.params, s2.params)
    assert int(s1.step) == 5
    assert all(np.isfinite(float(v)) for v in m1.values())
    assert set(m1) >= {"critic_loss", "actor_loss", "alpha", "entropy", "q_mean"}
    (s3, _) = _run(jax.random.key(4), filled_buffer, train_steps)
    assert not np.allclose(s1.params["actor"]["params"]["Mlp_0"]["Dense_0"]["kernel"],
                           s3.params["actor"]["params"]["Mlp_0"]["Dense_0"]["kernel"])


def test_vmap_over_seeds_equals_separate_runs(filled_buffer, train_steps):
    keys = jax.random.split(jax.random.key(5), 2)
    batched, _ = jax.vmap(lambda k: _run(k, filled_buffer, train_steps))(keys)
    for i in range(2):
        single, _ = _run(keys[i], filled_buffer, train_steps)
        jax.tree.map(lambda b, s: np.testing.assert_allclose(b[i], s, rtol=1e-4, atol=1e-5), batched.params, single.params)


def test_hparams_vmap_gives_different_agents(filled_buffer, train_steps):
    lrs = jnp.array([1e-4, 1e-2])
    hps = jax.vmap(lambda lr: sac.SacHparams.from_config(SMALL, critic_lr=lr))(lrs)
    states = jax.vmap(lambda hp: sac.init(jax.random.key(0), SMALL, STATE_SPEC, 2, hp))(hps)
    new, _ = jax.vmap(lambda s: train_steps(s, filled_buffer, jax.random.key(1)))(states)
    moved = [float(jnp.abs(new.params["critic"]["params"]["VmapMlp_0"]["Dense_0"]["kernel"][i]
                           - states.params["critic"]["params"]["VmapMlp_0"]["Dense_0"]["kernel"][i]).max())
             for i in range(2)]
    assert moved[1] > 10 * moved[0]


def test_image_update_runs_and_reconstruction_improves():
    spec = {"state": jax.ShapeDtypeStruct((3,), jnp.float32), "image": jax.ShapeDtypeStruct((2, 32, 32), jnp.float32)}
    config = sac.SacConfig(hidden=(64, 64), batch_size=16, encoder_features=(16, 32, 64),
                           **{**PAPER_SAC, "latent_dim": 16})
    # A larger autoencoder rate than the paper's 3e-5 so a few dozen steps show the trend.
    hp = sac.SacHparams.from_config(config, ae_lr=1e-3)
    state = sac.init(jax.random.key(0), config, spec, 4, hp)
    assert set(state.params) == {"actor", "critic", "encoder", "decoder", "state_head"}
    assert set(state.target_params) == {"critic", "encoder"}
    batch = random_transitions(jax.random.key(1), 16, spec, 4)
    _, blob = blobs(jax.random.key(2), 16, 32, 0.5, 0.05)
    batch = batch.replace(obs={**batch.obs, "image": jnp.stack([blob, 1 - blob], axis=1)})
    step = jax.jit(sac.update)
    losses = []
    for i in range(40):
        state, m = step(state, batch, jax.random.key(i))
        assert all(np.isfinite(float(v)) for v in m.values()), m
        losses.append(float(m["recon_loss"]))
    assert losses[-1] < 0.6 * losses[0], losses
    enc_moved = jax.tree.map(lambda a, b: float(jnp.abs(a - b).max()), state.params["encoder"], state.target_params["encoder"])
    assert max(jax.tree.leaves(enc_moved)) > 0  # target encoder is a lagged copy
    a = sac.act(state, {"state": jnp.zeros(3), "image": jnp.zeros((2, 32, 32))}, jax.random.key(0))
    assert a.shape == (4,) and np.all(np.abs(np.asarray(a)) <= 1.0)


def test_state_prediction_teaches_the_latent_where_the_blob_is():
    """With `state_prediction` > 0 the latent's linear head learns the state from the image (here
    the state is the blob's centre); at 0 (the paper's autoencoder) the head gets no gradient."""
    spec = {"state": jax.ShapeDtypeStruct((2,), jnp.float32), "image": jax.ShapeDtypeStruct((1, 16, 16), jnp.float32)}
    config = sac.SacConfig(hidden=(32, 32), batch_size=64, encoder_features=(8, 16, 16),
                           **{**PAPER_SAC, "latent_dim": 8})
    n = 64
    centres, blob = blobs(jax.random.key(2), n, 16, 0.6, 0.02)
    batch = random_transitions(jax.random.key(1), n, spec, 2)
    batch = batch.replace(obs={"state": centres, "image": blob[:, None]})
    step = jax.jit(sac.update)
    out = {}
    for weight in (0.0, 1.0):
        state = sac.init(jax.random.key(0), config, spec, 2, sac.SacHparams.from_config(
            config, ae_lr=3e-3, state_prediction=weight))
        head0 = state.params["state_head"]
        losses = []
        for i in range(150):
            state, m = step(state, batch, jax.random.key(i))
            losses.append(float(m["state_prediction_loss"]))
        out[weight] = (losses, jax.tree.map(lambda a, b: float(jnp.abs(a - b).max()), state.params["state_head"], head0))
    losses, moved = out[1.0]
    assert losses[-1] < 0.1 * losses[0] and losses[-1] < 0.02, losses[::25]  # centres' variance is 0.12
    assert max(jax.tree.leaves(moved)) > 0
    losses0, moved0 = out[0.0]
    assert max(jax.tree.leaves(moved0)) == 0.0 and losses0[-1] > 0.5 * losses0[0]
    with pytest.raises(ValueError, match="state_prediction must be >= 0"):
        sac.SacHparams.from_config(config, state_prediction=-1.0)


def test_error_prediction_trains_the_encoder_alone_and_the_latent_learns_the_label():
    """`error_prediction` > 0: a linear head learns each transition's label (here the blob's
    centre; the state is noise that does not tell it) from the latent, and the label reaches the
    encoder only: one update on two batches that differ in their labels alone leaves the same
    actor and critic and moves the encoder differently. The policy cannot be handed a label."""
    spec = {"state": jax.ShapeDtypeStruct((2,), jnp.float32), "image": jax.ShapeDtypeStruct((1, 16, 16), jnp.float32)}
    config = sac.SacConfig(hidden=(32, 32), batch_size=64, encoder_features=(8, 16, 16), error_prediction=1.0,
                           **{**PAPER_SAC, "latent_dim": 8})
    n = 64
    centres, blob = blobs(jax.random.key(2), n, 16, 0.6, 0.02)
    batch = random_transitions(jax.random.key(1), n, spec, 2)
    batch = batch.replace(obs={**batch.obs, "image": blob[:, None]}, label=centres)
    state = sac.init(jax.random.key(0), config, spec, 2, sac.SacHparams.from_config(config, ae_lr=3e-3), label_dim=2)
    assert set(state.params) == {"actor", "critic", "encoder", "decoder", "state_head", "error_head"}
    step = jax.jit(sac.update)

    a, _ = step(state, batch, jax.random.key(7))
    b, _ = step(state, batch.replace(label=-centres), jax.random.key(7))
    same = lambda k: jax.tree.all(jax.tree.map(lambda x, y: bool(jnp.array_equal(x, y)), a.params[k], b.params[k]))
    assert same("actor") and same("critic") and same("decoder") and not same("encoder") and not same("error_head")

    losses = []
    for i in range(150):
        state, m = step(state, batch, jax.random.key(i))
        losses.append(float(m["error_prediction_loss"]))
    assert losses[-1] < 0.1 * losses[0] and losses[-1] < 0.02, losses[::25]  # centres' variance is 0.12

    with pytest.raises(ValueError, match="keys"):   # the label is no input of the policy
        sac.act(state, {"state": jnp.zeros(2), "image": jnp.zeros((1, 16, 16)), "label": jnp.zeros(2)},
                jax.random.key(0))
    with pytest.raises(ValueError, match=r"batch.label must end in \(2,\)"):
        step(state, batch.replace(label=None), jax.random.key(0))
    with pytest.raises(ValueError, match="label_dim > 0 exactly when error_prediction > 0"):
        sac.init(jax.random.key(0), config, spec, 2)
    with pytest.raises(ValueError, match="label_dim > 0 exactly when error_prediction > 0"):
        sac.init(jax.random.key(0), dataclasses.replace(config, error_prediction=0.0), spec, 2, label_dim=2)
    with pytest.raises(ValueError, match="has no image"):
        sac.init(jax.random.key(0), config, {"state": spec["state"]}, 2, label_dim=2)
    with pytest.raises(ValueError, match="error_prediction must be a finite weight"):
        sac.SacConfig(error_prediction=-1.0)
    # Without an image the weight is ignored: the plain agent, no head, no label.
    plain = sac.init(jax.random.key(0), config, {"state": spec["state"]}, 2)
    assert set(plain.params) == {"actor", "critic"} and plain.label_dim == 0


def test_observe_keeps_running_mean_and_variance():
    agent = sac.init(jax.random.key(0), dataclasses.replace(SMALL, normalize_state=True), STATE_SPEC, 2)
    assert sac.state_scale(sac.init(jax.random.key(0), SMALL, STATE_SPEC, 2)) is None
    batches = [jax.random.normal(jax.random.key(i), (n, 3)) * jnp.array([0.01, 1.0, 50.0]) + i
               for i, n in enumerate((5, 64, 1))]
    for b in batches:
        agent = sac.observe(agent, b)
    mean, std = sac.state_scale(agent)
    data = np.concatenate([np.asarray(b) for b in batches])
    np.testing.assert_allclose(np.asarray(mean), data.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(std), data.std(0), rtol=1e-4)


def test_normalised_policy_ignores_the_state_units():
    # The same agent fed states in metres or in millimetres (statistics observed in those units)
    # acts identically: what it sees is the standardised state.
    cfg = dataclasses.replace(SMALL, normalize_state=True)
    agent = sac.init(jax.random.key(1), cfg, STATE_SPEC, 2)
    states = 0.01 * jax.random.normal(jax.random.key(2), (128, 3)) + 0.3
    metres, mm = sac.observe(agent, states), sac.observe(agent, 1000.0 * states)
    with jax.default_matmul_precision("highest"):  # TF32 on GPUs is off by ~1e-4 here
        a_m = sac.act(metres, {"state": states[:16]}, jax.random.key(3), True)
        a_mm = sac.act(mm, {"state": 1000.0 * states[:16]}, jax.random.key(3), True)
    np.testing.assert_allclose(np.asarray(a_m), np.asarray(a_mm), atol=1e-4)
    # Without normalisation the units matter.
    plain = sac.init(jax.random.key(1), SMALL, STATE_SPEC, 2)
    b_m = sac.act(plain, {"state": states[:16]}, jax.random.key(3), True)
    b_mm = sac.act(plain, {"state": 1000.0 * states[:16]}, jax.random.key(3), True)
    assert np.abs(np.asarray(b_m) - np.asarray(b_mm)).max() > 0.1


def test_bad_input_raises():
    with pytest.raises(ValueError, match="unknown hparam"):
        sac.SacHparams.from_config(SMALL, learning_rate=1e-3)
    with pytest.raises(ValueError, match="gamma"):
        sac.SacHparams.from_config(SMALL, gamma=1.5)
    with pytest.raises(ValueError, match="actor_lr"):
        sac.SacConfig(actor_lr=float("nan"))
    with pytest.raises(ValueError, match="activation"):
        sac.SacConfig(activation="gelu6")
    with pytest.raises(ValueError, match="'state'"):
        sac.init(jax.random.key(0), SMALL, {"image": jax.ShapeDtypeStruct((1, 32, 32), jnp.float32)}, 2)
    with pytest.raises(ValueError, match="vector"):
        sac.init(jax.random.key(0), SMALL, {"state": jax.ShapeDtypeStruct((3, 2), jnp.float32)}, 2)
    state = sac.init(jax.random.key(0), SMALL, STATE_SPEC, 2)
    with pytest.raises(ValueError, match=r"obs\['state'\]"):
        sac.act(state, {"state": jnp.zeros(4)}, jax.random.key(0))
    with pytest.raises(ValueError, match="keys"):
        sac.act(state, {"state": jnp.zeros(3), "image": jnp.zeros((1, 8, 8))}, jax.random.key(0))


# --- Pendulum -----------------------------------------------------------------------------


def test_pendulum_physics():
    env = Pendulum()
    s = env.reset(jax.random.key(0))
    # Upright at rest with no torque: stays, zero cost.
    up = s.replace(th=jnp.array(0.0), thdot=jnp.array(0.0))
    nxt = env.step(up, jnp.zeros(1))
    assert float(nxt.th) == 0.0 and float(nxt.reward) == 0.0
    # One step by the Gymnasium equations, torque 2 * 0.5 = 1.
    s0 = s.replace(th=jnp.array(0.5), thdot=jnp.array(0.0))
    nxt = env.step(s0, jnp.array([0.5]))
    thdot = (15.0 * np.sin(0.5) + 3.0) * 0.05
    np.testing.assert_allclose(float(nxt.thdot), thdot, rtol=1e-6)
    np.testing.assert_allclose(float(nxt.th), 0.5 + thdot * 0.05, rtol=1e-6)
    np.testing.assert_allclose(float(nxt.reward), -(0.25 + 0.001), rtol=1e-6)
    np.testing.assert_allclose(nxt.obs["state"], [np.cos(nxt.th), np.sin(nxt.th), thdot], rtol=1e-6)
    # Speed is clipped at 8; the action at [-1, 1].
    fast = env.step(s.replace(th=jnp.array(1.5), thdot=jnp.array(7.9)), jnp.array([5.0]))
    assert float(fast.thdot) == 8.0
    np.testing.assert_allclose(float(fast.reward), -(1.5**2 + 0.1 * 7.9**2 + 0.001 * 4.0), rtol=1e-6)
    np.testing.assert_allclose(float(angle_normalize(jnp.array(3 * np.pi / 2))), -np.pi / 2, rtol=1e-6)


def test_pendulum_reset_range_and_truncation():
    env = Pendulum()
    states = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), 500))
    assert np.all(np.abs(states.th) <= np.pi) and np.all(np.abs(states.thdot) <= 1.0)
    assert np.std(states.th) > 1.5  # spread over the whole circle
    s = env.reset(jax.random.key(1))

    def body(s, _):
        s = env.step(s, jnp.zeros(1))
        return s, (s.terminated, s.truncated)

    _, (term, trunc) = jax.lax.scan(body, s, None, length=200)
    assert not np.any(term)
    assert np.flatnonzero(np.asarray(trunc)).tolist() == [199]
    with pytest.raises(ValueError, match="action"):
        env.step(s, jnp.zeros(2))


def test_short_pendulum_run_beats_random_policy():
    env = Pendulum()
    loop = sac_loop.LoopConfig(buffer_capacity=5000, random_steps=1000)
    config = sac.SacConfig(**PAPER_SAC)
    hp = sac.SacHparams.from_config(config, actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3)
    ls = sac_loop.init(jax.random.key(0), env, config, loop, hp)
    ls, warm = jax.jit(lambda s: sac_loop.run(s, env, loop, loop.random_steps, learn=False))(ls)
    random_return = float(np.nanmean(warm["episode_return"]))
    ls, log = jax.jit(lambda s: sac_loop.run(s, env, loop, 3000, learn=True))(ls)
    assert all(np.all(np.isfinite(v)) for k, v in log.items() if k != "episode_return")
    returns = sac_loop.evaluate(ls.agent, env, jax.random.key(1), 10)
    assert random_return < -900, random_return
    assert float(returns.mean()) > -600, returns
