"""GMR against the `gmr` package, a log-space numpy reference, and under jit / vmap / grad."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gmr import GMM as GmrGMM
from scipy.special import logsumexp

from sacgmm_jax.skill import gmm as G
from sacgmm_jax.skill import gmr
from sacgmm_jax._compat import enable_x64

# (K, joint dim D, input indices): K in {1, 3, 7}, D 2..6, contiguous and non-contiguous inputs.
CASES = [
    (1, 2, (0,)),
    (3, 2, (1,)),
    (7, 2, (0,)),
    (3, 3, (2, 0)),
    (7, 4, (1, 3)),
    (1, 5, (4, 1, 2)),
    (3, 6, (0, 1, 2)),
    (7, 6, (5, 0, 3)),
]


def random_arrays(rng, k, d):
    a = rng.normal(size=(k, d, d))
    covs = a @ a.transpose(0, 2, 1) / d + 0.1 * np.eye(d)
    return rng.dirichlet(np.ones(k)), 2.0 * rng.normal(size=(k, d)), covs


def queries(rng, n_in, far=1e3):
    near = 2.0 * rng.normal(size=(12, n_in))
    directions = rng.normal(size=(4, n_in))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return np.concatenate([near, far * directions])


def reference_predict(priors, means, covs, in_idx, x):
    """Float64 numpy GMR with log-space weights (independent of `gmr`). x (Q, Di) -> (Q, Do)."""
    in_idx = list(in_idx)
    out_idx = [i for i in range(means.shape[1]) if i not in in_idx]
    log_w, cond_means = [], []
    for p, m, c in zip(priors, means, covs):
        s_ii, s_oi = c[np.ix_(in_idx, in_idx)], c[np.ix_(out_idx, in_idx)]
        diff = x - m[in_idx]
        sol = np.linalg.solve(s_ii, diff.T).T
        maha = np.sum(diff * sol, axis=1)
        with np.errstate(divide="ignore"):
            log_w.append(np.log(p) - 0.5 * (maha + np.linalg.slogdet(2 * np.pi * s_ii)[1]))
        cond_means.append(m[out_idx] + sol @ s_oi.T)
    log_w = np.stack(log_w, axis=1)
    w = np.exp(log_w - logsumexp(log_w, axis=1, keepdims=True))
    return np.einsum("qk,kqo->qo", w, np.stack(cond_means))


@pytest.mark.parametrize("k,d,in_idx", CASES)
def test_regress_and_condition_match_gmr_float64(k, d, in_idx):
    rng = np.random.default_rng(100 * k + d)
    priors, means, covs = random_arrays(rng, k, d)
    ref = GmrGMM(n_components=k, priors=priors, means=means, covariances=covs)
    x = queries(rng, len(in_idx))
    expected = ref.predict(np.array(in_idx), x)
    assert np.all(np.isfinite(expected))
    with enable_x64(True):
        gmm = G.from_arrays(priors, means, covs)
        got = np.asarray(gmr.regress(gmm, in_idx, jnp.asarray(x)))
        cond = gmr.condition(gmm, in_idx)
        conditionals = []
        for xi in x[[0, 1, -1]]:
            mean, cov = gmr.predict_cov(cond, jnp.asarray(xi))
            priors_y, means_y, covs_y = G.to_arrays(gmr.conditional_gmm(cond, jnp.asarray(xi)))
            conditionals.append((xi, np.asarray(mean), np.asarray(cov), priors_y, means_y, covs_y))
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
    for xi, mean, cov, priors_y, means_y, covs_y in conditionals:
        ref_cond = ref.condition(np.array(in_idx), xi)
        mvn = ref_cond.to_mvn()
        np.testing.assert_allclose(mean, mvn.mean, rtol=1e-9, atol=1e-9 * np.abs(mvn.mean).max())
        np.testing.assert_allclose(cov, mvn.covariance, rtol=1e-9, atol=1e-9 * np.abs(mvn.covariance).max())
        np.testing.assert_allclose(priors_y, ref_cond.priors, atol=1e-9)
        np.testing.assert_allclose(means_y, ref_cond.means, rtol=1e-9, atol=1e-9 * np.abs(ref_cond.means).max())
        np.testing.assert_allclose(covs_y, ref_cond.covariances, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("k,d,in_idx", CASES[1::2])
def test_regress_float32_within_1e3_of_gmr(k, d, in_idx):
    rng = np.random.default_rng(100 * k + d)
    priors, means, covs = random_arrays(rng, k, d)
    x = queries(rng, len(in_idx))
    expected = GmrGMM(n_components=k, priors=priors, means=means, covariances=covs).predict(np.array(in_idx), x)
    gmm = G.from_arrays(priors, means, covs, dtype=jnp.float32)
    got = np.asarray(gmr.regress(gmm, in_idx, jnp.asarray(x, jnp.float32)))
    assert got.dtype == np.float32
    # Relative to each query's output magnitude (far queries have outputs ~1e3).
    rel = np.abs(got - expected).max(axis=1) / np.abs(expected).max(axis=1)
    assert rel.max() < 1e-3, rel


def test_far_query_where_gmr_gives_nan_matches_log_space_reference():
    # gmr normalises weights by the largest exponent only, so when that component has prior 0
    # and every other term underflows it returns NaN; compare against our float64 reference.
    priors = np.array([0.0, 0.5, 0.5])
    means = np.array([[30.0, 0.0], [0.0, 1.0], [-1.0, -1.0]])
    covs = np.stack([np.eye(2) * s for s in (0.1, 0.01, 0.01)])
    x = np.array([[1e3], [-1e3], [0.5]])
    with np.errstate(invalid="ignore"):
        from_gmr = GmrGMM(n_components=3, priors=priors, means=means, covariances=covs).predict(np.array([0]), x)
    assert np.isnan(from_gmr[0]).all()
    expected = reference_predict(priors, means, covs, (0,), x)
    with enable_x64(True):
        got = np.asarray(gmr.regress(G.from_arrays(priors, means, covs), (0,), jnp.asarray(x)))
    got32 = np.asarray(gmr.regress(G.from_arrays(priors, means, covs, dtype=jnp.float32), (0,), jnp.asarray(x, jnp.float32)))
    np.testing.assert_allclose(got, expected, rtol=1e-9)
    np.testing.assert_allclose(got32, expected, rtol=1e-3)


@pytest.mark.parametrize("k,d,in_idx", [(3, 6, (0, 1, 2)), (7, 3, (0, 1)), (3, 5, (4, 0))])
@pytest.mark.parametrize("x64", [False, True])
def test_predict_soa_equals_predict(k, d, in_idx, x64):
    rng = np.random.default_rng(7 * k + d)
    priors, means, covs = random_arrays(rng, k, d)
    x = queries(rng, len(in_idx))
    with enable_x64(x64):
        dtype = jnp.float64 if x64 else jnp.float32
        cond = gmr.condition(G.from_arrays(priors, means, covs, dtype=dtype), in_idx)
        xs = jnp.asarray(x, dtype)
        soa = np.asarray(jax.jit(gmr.predict_soa)(cond, xs.T)).T
        aos = np.asarray(jax.jit(jax.vmap(gmr.predict, in_axes=(None, 0)))(cond, xs))
    tol = 1e-12 if x64 else 1e-5
    np.testing.assert_allclose(soa, aos, rtol=tol, atol=tol * np.abs(aos).max())


def test_jit_and_vmap_over_gmms_match_eager_loop():
    rng = np.random.default_rng(11)
    gmms = [G.from_arrays(*random_arrays(rng, 3, 4)) for _ in range(3)]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *gmms)
    x = jnp.asarray(queries(rng, 2), jnp.float32)
    in_idx = (3, 1)
    batched = jax.jit(jax.vmap(lambda g: gmr.regress(g, in_idx, x)))(stacked)
    assert batched.shape == (3, x.shape[0], 2)
    for b, g in enumerate(gmms):
        np.testing.assert_allclose(batched[b], gmr.regress(g, in_idx, x), rtol=1e-5, atol=1e-5)


def _central_difference(f, p, v, h):
    return (f(jax.tree.map(lambda a, b: a + h * b, p, v)) - f(jax.tree.map(lambda a, b: a - h * b, p, v))) / (2 * h)


def test_grad_wrt_queries_and_parameters_matches_finite_differences_float64():
    rng = np.random.default_rng(12)
    priors, means, covs = random_arrays(rng, 3, 4)
    in_idx = (2, 0)
    x = queries(rng, 2)[[0, 1, 2, -1]]
    with enable_x64(True):
        gmm = G.from_arrays(priors, means, covs)
        xs = jnp.asarray(x)
        weights = jnp.asarray(rng.normal(size=(len(x), 2)))

        def loss_x(q):
            mean, cov = gmr.predict_cov(gmr.condition(gmm, in_idx), q)
            return jnp.sum(mean * jnp.array([1.0, -2.0])) + jnp.trace(cov)

        for q in xs:
            g = jax.jit(jax.grad(loss_x))(q)
            assert np.all(np.isfinite(g))
            fd = np.array([_central_difference(loss_x, q, e, 1e-6) for e in jnp.eye(2)])
            np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-7)

        def loss_p(p):
            return jnp.sum(weights * gmr.regress(p, in_idx, xs))

        grads = jax.jit(jax.grad(loss_p))(gmm)
        assert all(np.all(np.isfinite(a)) for a in jax.tree.leaves(grads))
        direction = G.Gmm(
            log_priors=jnp.asarray(rng.normal(size=3)),
            means=jnp.asarray(rng.normal(size=(3, 4))),
            chol=jnp.asarray(np.tril(rng.normal(size=(3, 4, 4)))),
        )
        analytic = sum(jnp.vdot(a, b) for a, b in zip(jax.tree.leaves(grads), jax.tree.leaves(direction)))
        np.testing.assert_allclose(analytic, _central_difference(loss_p, gmm, direction, 1e-6), rtol=1e-6)


@pytest.mark.parametrize(
    "call,match",
    [
        (lambda g: gmr.condition(g, (0, 4)), r"in_idx \[4\] out of range"),
        (lambda g: gmr.condition(g, (0, 1), (1, 2)), r"share dimensions \[1\]"),
        (lambda g: gmr.condition(g, (0, 1, 2, 3)), "out_idx must not be empty"),
        (lambda g: gmr.predict(gmr.condition(g, (0,)), jnp.zeros(2)), r"query must have shape \(1,\)"),
        (lambda g: gmr.regress(g, (0, 2), jnp.zeros(5)), r"queries must have shape \(Q, 2\)"),
        (lambda g: gmr.predict_soa(gmr.condition(g, (0, 2)), jnp.zeros((5, 2))), r"queries must have shape \(2, Q\)"),
    ],
)
def test_bad_indices_and_query_shapes_raise(call, match):
    gmm = G.from_arrays(*random_arrays(np.random.default_rng(13), 2, 4))
    with pytest.raises(ValueError, match=match):
        call(gmm)
