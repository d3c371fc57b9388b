"""EM: recovery of a known mixture, closed form for K=1, padding, vmap, stopping, validation."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sacgmm_jax.skill import em
from sacgmm_jax.skill import gmm as G

K = 3


def mean_log_likelihood(gmm, x):
    return float(jnp.mean(jax.vmap(lambda xi: G.log_pdf(gmm, xi))(x)))


@pytest.fixture(scope="module")
def truth():
    means = np.array([[0.0, 0.0, 0.0], [4.0, 1.0, -1.0], [-1.0, 4.0, 2.0]])
    a = np.random.default_rng(0).normal(size=(K, 3, 3))
    covs = 0.3 * a @ a.transpose(0, 2, 1) + 0.2 * np.eye(3)
    return G.from_arrays(np.array([0.5, 0.3, 0.2]), means, covs)


@pytest.fixture(scope="module")
def data_sets(truth):
    """Three data sets of 300, 400, 500 points, zero-padded to 500 with weight 0."""
    lengths = (300, 400, 500)
    x = np.zeros((3, 500, 3), np.float32)
    w = np.zeros((3, 500), np.float32)
    for b, n in enumerate(lengths):
        x[b, :n] = np.asarray(G.sample(truth, jax.random.key(10 + b), n))
        x[b, n:] = 1e3  # garbage that must be ignored
        w[b, :n] = 1.0
    return x, w


def test_recovers_generating_mixture_on_held_out_data(truth):
    train = G.sample(truth, jax.random.key(1), 1500)
    test = G.sample(truth, jax.random.key(2), 4000)
    fit, info = em.fit_em(jax.random.key(3), train, K, n_restarts=3, max_iter=100)
    gap = mean_log_likelihood(truth, test) - mean_log_likelihood(fit, test)
    assert abs(gap) < 0.05, gap
    assert bool(info.converged) and 0 < int(info.n_iter) < 100
    assert float(info.log_likelihood) == float(jnp.max(info.restart_log_likelihoods))
    G.validate(fit)


def test_single_component_is_weighted_sample_moments():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(250, 4)).astype(np.float32) @ rng.normal(size=(4, 4)).astype(np.float32)
    w = rng.uniform(0.5, 2.0, size=250).astype(np.float32)
    w[200:] = 0.0
    x[200:] = -1e3  # padding
    reg = 1e-3
    fit, info = em.fit_em(jax.random.key(0), x, 1, weights=w, n_restarts=2, reg=reg)
    mean = w @ x / w.sum()
    cov = np.einsum("n,ni,nj->ij", w, x - mean, x - mean) / w.sum() + reg * np.eye(4)
    np.testing.assert_allclose(fit.means[0], mean, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(fit.covariances[0], cov, rtol=1e-4, atol=1e-4)
    assert int(info.n_iter) <= 2  # one M-step reaches the fixed point


def test_vmap_over_data_sets_and_seeds_equals_separate_fits(data_sets, truth):
    x, w = data_sets
    keys = jax.random.split(jax.random.key(5), 3)
    batch, info = em.fit_em_batch(keys, x, K, weights=w, n_restarts=2, max_iter=100)
    assert batch.means.shape == (3, K, 3)
    for b in range(3):
        single, single_info = em.fit_em(keys[b], x[b], K, weights=w[b], n_restarts=2, max_iter=100)
        for got, want in zip(jax.tree.leaves(jax.tree.map(lambda a: a[b], batch)), jax.tree.leaves(single)):
            np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(info.log_likelihood[b], single_info.log_likelihood, rtol=1e-5)
        # Padding at 1e3 is ignored: no component is pulled towards it.
        assert float(jnp.abs(batch.means[b]).max()) < 10.0


def test_max_iter_caps_iterations_and_reg_keeps_degenerate_data_definite():
    rng = np.random.default_rng(6)
    t = rng.uniform(-1, 1, size=(300, 1)).astype(np.float32)
    line = np.concatenate([t, 2 * t, np.zeros_like(t)], axis=1)  # rank-1 data in 3-D
    fit, info = em.fit_em(jax.random.key(7), line, 2, n_restarts=2, max_iter=3, tol=0.0, reg=1e-3)
    assert int(info.n_iter) == 3 and not bool(info.converged)
    eig = np.linalg.eigvalsh(np.asarray(fit.covariances))
    assert np.all(np.isfinite(eig)) and eig.min() > 0.9e-3


@pytest.mark.parametrize(
    "x,k,kwargs,match",
    [
        (np.zeros(10), 2, {}, "data must have shape \\(N, D\\), got ndim 1"),
        (np.full((10, 2), np.nan), 2, {}, "data contain NaN or inf"),
        (np.zeros((4, 2)), 5, {}, "n_components=5 is larger than the number of points \\(4\\)"),
        (np.zeros((10, 2)), 3, {"weights": np.r_[np.ones(2), np.zeros(8)]}, "larger than the number of points \\(2\\)"),
        (np.zeros((10, 2)), 0, {}, "n_components must be an integer >= 1"),
        (np.zeros((10, 2)), 2, {"reg": -1.0}, "reg must be finite and >= 0"),
        (np.zeros((10, 2)), 2, {"weights": np.ones(9)}, "weights must have shape \\(10,\\)"),
        (np.zeros((10, 2)), 2, {"weights": -np.ones(10)}, "weights must be finite and >= 0"),
    ],
)
def test_bad_input_raises_value_error(x, k, kwargs, match):
    with pytest.raises(ValueError, match=match):
        em.fit_em(jax.random.key(0), x, k, **kwargs)


def test_batch_rejects_wrong_ndim_and_key_count():
    with pytest.raises(ValueError, match="data must have shape \\(B, N, D\\)"):
        em.fit_em_batch(jax.random.split(jax.random.key(0), 2), np.zeros((10, 2)), 2)
    with pytest.raises(ValueError, match="need one key per data set"):
        em.fit_em_batch(jax.random.split(jax.random.key(0), 2), np.zeros((3, 10, 2)), 2)
