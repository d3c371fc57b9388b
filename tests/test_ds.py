"""DS rollouts against closed forms, speed limits, jit/vmap; trajectory metrics."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.linalg import expm

from sacgmm_jax.skill import ds, metrics as ds_metrics

A2 = np.array([[-1.0, 2.0], [-2.0, -0.5]])  # stable spiral
A3 = np.array([[-0.7, 1.0, 0.0], [-1.0, -0.7, 0.3], [0.0, -0.3, -0.2]])


@pytest.mark.parametrize("a", [A2, A3])
def test_rk4_matches_matrix_exponential(a):
    x0 = np.linspace(1.0, -0.5, a.shape[0])
    dt, n = 0.01, 300
    traj = ds.rollout(lambda x: jnp.asarray(a, x.dtype) @ x, jnp.asarray(x0), dt=dt, n_steps=n, method="rk4")
    assert traj.shape == (n + 1, a.shape[0])
    want = np.stack([expm(a * dt * i) @ x0 for i in range(n + 1)])
    np.testing.assert_allclose(np.asarray(traj), want, atol=2e-5)


def test_euler_is_first_order_accurate():
    x0 = np.array([1.0, 0.5])
    t_end = 2.0
    want = expm(A2 * t_end) @ x0
    errors = []
    for n in (200, 400):
        traj = ds.rollout(lambda x: jnp.asarray(A2, x.dtype) @ x, jnp.asarray(x0), dt=t_end / n, n_steps=n)
        errors.append(np.linalg.norm(np.asarray(traj[-1]) - want))
    assert errors[0] < 2e-2
    assert 1.6 < errors[0] / errors[1] < 2.4  # halving dt halves the error


def test_speed_limit_clips_norm_and_keeps_direction():
    v_const = jnp.array([3.0, 4.0])  # speed 5
    traj = ds.rollout(lambda x: v_const, jnp.zeros(2), dt=0.1, n_steps=10, max_speed=1.0)
    steps = np.diff(np.asarray(traj), axis=0) / 0.1
    np.testing.assert_allclose(np.linalg.norm(steps, axis=1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(steps / np.linalg.norm(steps, axis=1, keepdims=True), np.tile([0.6, 0.8], (10, 1)),
                               rtol=1e-5)
    slow = ds.rollout(lambda x: 0.1 * v_const, jnp.zeros(2), dt=0.1, n_steps=3, max_speed=1.0)
    np.testing.assert_allclose(np.asarray(slow[-1]), [0.09, 0.12], rtol=1e-5)  # under the limit: untouched


def test_rollout_jit_and_vmap_over_starts_match_single_runs():
    starts = jnp.asarray(np.random.default_rng(0).normal(size=(5, 2)), jnp.float32)
    f = lambda x: jnp.asarray(A2, x.dtype) @ x  # noqa: E731
    run = jax.jit(jax.vmap(lambda x0, dt: ds.rollout(f, x0, dt=dt, n_steps=50, max_speed=2.0), in_axes=(0, None)))
    batch = run(starts, 0.02)
    assert batch.shape == (5, 51, 2)
    for i in range(5):
        single = ds.rollout(f, starts[i], dt=0.02, n_steps=50, max_speed=2.0)
        np.testing.assert_allclose(np.asarray(batch[i]), np.asarray(single), rtol=1e-5, atol=1e-6)


def test_rollout_bad_arguments():
    f = lambda x: -x  # noqa: E731
    with pytest.raises(ValueError, match="method"):
        ds.rollout(f, jnp.ones(2), dt=0.1, n_steps=3, method="midpoint")
    with pytest.raises(ValueError, match="x0 must have shape"):
        ds.rollout(f, jnp.ones((4, 2)), dt=0.1, n_steps=3)
    with pytest.raises(ValueError, match="n_steps"):
        ds.rollout(f, jnp.ones(2), dt=0.1, n_steps=-1)


def test_velocity_rmse_and_seds_error_closed_form():
    true = jnp.array([[1.0, 0.0], [0.0, 2.0], [5.0, 5.0]])
    pred = jnp.array([[1.0, 1.0], [0.0, 2.0], [0.0, 0.0]])
    mask = jnp.array([True, True, False])
    np.testing.assert_allclose(ds_metrics.velocity_rmse(pred, true, mask), np.sqrt(0.5), rtol=1e-6)
    # Per-point RMS over the 2 dims: point 0 sqrt(1/2), point 1 zero; mean over the 2 points.
    np.testing.assert_allclose(ds_metrics.lpvds_rmse(pred, true, mask), np.sqrt(0.5) / 2, rtol=1e-6)
    # Point 0: cos = 1/sqrt(2), relative squared error 1; point 1 exact.
    e0 = np.sqrt(0.6 * (1 - 1 / np.sqrt(2)) ** 2 + 0.4 * 1.0 / (1.0 + 0.01))
    np.testing.assert_allclose(ds_metrics.seds_velocity_error(pred, true, mask, speed_floor=0.1), e0 / 2, rtol=1e-4)
    # Default floor: 5% of the rms speed of the masked-in demo samples (sqrt(2.5) here).
    e0 = np.sqrt(0.6 * (1 - 1 / np.sqrt(2)) ** 2 + 0.4 * 1.0 / (1.0 + 0.0025 * 2.5))
    np.testing.assert_allclose(ds_metrics.seds_velocity_error(pred, true, mask), e0 / 2, rtol=1e-4)


def test_dtw_against_brute_force_dynamic_programme():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(7, 2)), rng.normal(size=(9, 2))
    c = np.linalg.norm(a[:, None] - b[None], axis=-1)
    acc = np.full((8, 10), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, 8):
        for j in range(1, 10):
            acc[i, j] = c[i - 1, j - 1] + min(acc[i - 1, j], acc[i, j - 1], acc[i - 1, j - 1])
    # Padding at the end (with junk values) must not change the result.
    a_pad = np.concatenate([a, 100 * np.ones((3, 2))])
    mask_a = np.r_[np.ones(7, bool), np.zeros(3, bool)]
    got = ds_metrics.dtw_distance(jnp.asarray(a_pad), jnp.asarray(b), jnp.asarray(mask_a), jnp.ones(9, bool))
    np.testing.assert_allclose(got, acc[7, 9], rtol=1e-5)
    same = ds_metrics.dtw_distance(jnp.asarray(a), jnp.asarray(a), jnp.ones(7, bool), jnp.ones(7, bool))
    assert float(same) == 0.0
