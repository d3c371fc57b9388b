"""Gmm densities against a float64 scipy reference, sampling moments, marginals, validation."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from sacgmm_jax.skill import gmm as G
from sacgmm_jax._compat import enable_x64


def random_arrays(rng, k, d, spread=3.0):
    a = rng.normal(size=(k, d, d))
    covs = a @ a.transpose(0, 2, 1) / d + 0.05 * np.eye(d)
    return rng.dirichlet(np.ones(k)), spread * rng.normal(size=(k, d)), covs


def reference_log_joint(priors, means, covs, x):
    """log pi_k + log N(x | mu_k, Sigma_k) in float64 scipy. x (N, D) -> (N, K)."""
    return np.stack(
        [np.log(p) + multivariate_normal(m, c).logpdf(x) for p, m, c in zip(priors, means, covs)], axis=-1
    ).reshape(len(x), len(priors))


def query_points(rng, d, n_near=20, far=1e4):
    near = 3.0 * rng.normal(size=(n_near, d))
    directions = rng.normal(size=(6, d))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return np.concatenate([near, far * directions])


@pytest.mark.parametrize("k,d", [(1, 2), (3, 3), (7, 5)])
def test_log_pdf_and_responsibilities_match_scipy_far_and_near_float64(k, d):
    rng = np.random.default_rng(k * 10 + d)
    priors, means, covs = random_arrays(rng, k, d)
    x = query_points(rng, d)
    joint = reference_log_joint(priors, means, covs, x)
    ref_log_pdf = logsumexp(joint, axis=-1)
    ref_log_resp = joint - ref_log_pdf[:, None]
    with enable_x64(True):
        gmm = G.from_arrays(priors, means, covs)
        xs = jnp.asarray(x)
        log_pdf = np.asarray(jax.vmap(lambda xi: G.log_pdf(gmm, xi))(xs))
        log_resp = np.asarray(jax.vmap(lambda xi: G.log_responsibilities(gmm, xi))(xs))
    assert np.all(np.isfinite(log_pdf)) and np.all(np.isfinite(log_resp))
    np.testing.assert_allclose(log_pdf, ref_log_pdf, rtol=1e-10)
    np.testing.assert_allclose(log_resp, ref_log_resp, rtol=1e-9, atol=1e-9)


def test_log_pdf_and_responsibilities_float32_far_from_every_component():
    rng = np.random.default_rng(1)
    priors, means, covs = random_arrays(rng, 7, 4)
    x = query_points(rng, 4)
    joint = reference_log_joint(priors, means, covs, x)
    gmm = G.from_arrays(priors, means, covs, dtype=jnp.float32)
    xs = jnp.asarray(x, jnp.float32)
    log_pdf = np.asarray(jax.vmap(lambda xi: G.log_pdf(gmm, xi))(xs))
    resp = np.asarray(jax.vmap(lambda xi: G.responsibilities(gmm, xi))(xs))
    assert np.all(np.isfinite(log_pdf)) and np.all(np.isfinite(resp))
    np.testing.assert_allclose(log_pdf, logsumexp(joint, axis=-1), rtol=1e-5)
    np.testing.assert_allclose(resp, np.exp(joint - logsumexp(joint, axis=-1, keepdims=True)), atol=1e-4)


def test_sample_moments_match_mixture():
    rng = np.random.default_rng(2)
    priors, means, covs = random_arrays(rng, 3, 3, spread=2.0)
    gmm = G.from_arrays(priors, means, covs)
    n = 40_000
    x = np.asarray(G.sample(gmm, jax.random.key(0), n))
    mean = priors @ means
    cov = np.einsum("k,kij->ij", priors, covs + np.einsum("ki,kj->kij", means, means)) - np.outer(mean, mean)
    scale = np.sqrt(np.diag(cov))
    assert x.shape == (n, 3)
    np.testing.assert_allclose(x.mean(0), mean, atol=5 * scale.max() / np.sqrt(n))
    np.testing.assert_allclose(np.cov(x.T), cov, atol=0.05 * np.abs(cov).max())
    np.testing.assert_array_equal(np.asarray(G.sample(gmm, jax.random.key(0), n)), x)
    assert not np.allclose(np.asarray(G.sample(gmm, jax.random.key(1), n)), x)


def test_marginal_non_contiguous_matches_scipy():
    rng = np.random.default_rng(3)
    priors, means, covs = random_arrays(rng, 3, 5)
    idx = (4, 1)
    x = 2.0 * rng.normal(size=(10, 2))
    ref = logsumexp(reference_log_joint(priors, means[:, idx], covs[:, idx][:, :, idx], x), axis=-1)
    with enable_x64(True):
        marg = G.marginal(G.from_arrays(priors, means, covs), idx)
        got = np.asarray(jax.vmap(lambda xi: G.log_pdf(marg, xi))(jnp.asarray(x)))
    assert marg.dim == 2
    np.testing.assert_allclose(got, ref, rtol=1e-10)


def test_round_trip_arrays_and_validate_accepts_good_mixture():
    rng = np.random.default_rng(4)
    priors, means, covs = random_arrays(rng, 3, 2)
    with enable_x64(True):
        gmm = G.validate(G.from_arrays(priors, means, covs))
        p, m, c = G.to_arrays(gmm)
    np.testing.assert_allclose(p, priors, rtol=1e-12)
    np.testing.assert_allclose(m, means, rtol=1e-12)
    np.testing.assert_allclose(c, covs, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize(
    "change,match",
    [
        (lambda p, m, c: (p, m, c[:, :1]), "covariances must have shape"),
        (lambda p, m, c: (p, m[0], c), r"means must have shape \(K, D\)"),
        (lambda p, m, c: (p[:2], m, c), "priors must have shape"),
        (lambda p, m, c: (p, m, c.at[1, 0, 0].set(-1.0)), "component 1 is not positive definite"),
        (lambda p, m, c: (p, m, c.at[2, 0, 1].add(0.5)), "component 2 is not symmetric"),
        (lambda p, m, c: (p, m.at[0, 0].set(np.nan), c), "means contain NaN"),
        (lambda p, m, c: (p * 2, m, c), "sum to 1"),
    ],
)
def test_from_arrays_rejects_bad_input(change, match):
    rng = np.random.default_rng(5)
    arrays = tuple(jnp.asarray(a) for a in random_arrays(rng, 3, 2))
    with pytest.raises(ValueError, match=match):
        G.from_arrays(*change(*arrays))


@pytest.mark.parametrize(
    "change,match",
    [
        (lambda g: g.replace(chol=g.chol.at[0, 0, 0].set(-1.0)), "component 0 has a non-positive diagonal"),
        (lambda g: g.replace(chol=g.chol.at[1, 0, 1].set(0.3)), "component 1 is not lower-triangular"),
        (lambda g: g.replace(log_priors=g.log_priors + 1.0), "priors must sum to 1"),
        (lambda g: g.replace(means=g.means.at[0, 1].set(jnp.inf)), "means contain NaN or inf"),
        (lambda g: g.replace(chol=g.chol[:, :1]), "chol must have shape"),
    ],
)
def test_validate_rejects_bad_mixture(change, match):
    gmm = G.from_arrays(*random_arrays(np.random.default_rng(6), 3, 2))
    with pytest.raises(ValueError, match=match):
        G.validate(change(gmm))


@pytest.mark.parametrize(
    "idx,match", [((0, 5), r"\[5\] out of range"), ((1, 1), "repeats"), ((), "must not be empty"), ((0.5,), "integers")]
)
def test_marginal_rejects_bad_indices(idx, match):
    gmm = G.from_arrays(*random_arrays(np.random.default_rng(7), 2, 3))
    with pytest.raises(ValueError, match=match):
        G.marginal(gmm, idx)
