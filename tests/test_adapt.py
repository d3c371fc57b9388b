import numpy as np
import jax
import jax.numpy as jnp
import pytest

from sacgmm_jax.skill import gmm as gmm_lib
from sacgmm_jax.skill import gmr, seds, stability
from sacgmm_jax.refine.adapt import DeltaConfig, action_dim, apply_delta


def _random_gmm(key, k=3, d=6):
    k1, k2, k3 = jax.random.split(key, 3)
    a = jax.random.normal(k3, (k, d, d))
    covs = np.asarray(a @ jnp.swapaxes(a, -1, -2)) + 0.1 * np.eye(d)
    priors = np.asarray(jax.nn.softmax(jax.random.normal(k1, (k,))))
    return gmm_lib.from_arrays(priors, np.asarray(jax.random.normal(k2, (k, d))), covs)


CONFIGS = [DeltaConfig(), DeltaConfig(cov_mode="cholesky", cov_scale=0.5),
           DeltaConfig(adapt_covs=False), DeltaConfig(adapt_priors=False, adapt_means=False),
           DeltaConfig(adapt_attractor=True), DeltaConfig(stable=True),
           DeltaConfig(stable=True, adapt_attractor=True, cov_mode="cholesky", cov_scale=0.5)]


@pytest.mark.parametrize("cfg", CONFIGS)
def test_zero_action_is_base_exactly(cfg):
    base = _random_gmm(jax.random.key(0))
    out = apply_delta(base, jnp.zeros(action_dim(3, 6, cfg)), cfg)
    for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(base)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("cfg", CONFIGS)
def test_random_and_extreme_actions_stay_valid(cfg):
    base = _random_gmm(jax.random.key(1))
    n = action_dim(3, 6, cfg)
    acts = jnp.concatenate([
        jax.random.uniform(jax.random.key(2), (64, n), minval=-1, maxval=1),
        jnp.ones((1, n)), -jnp.ones((1, n)), 50.0 * jnp.ones((1, n)),  # out of range is clipped
        jnp.where(jnp.arange(n) % 2 == 0, 1.0, -1.0)[None],
    ])
    out = jax.vmap(lambda a: apply_delta(base, a, cfg))(acts)
    priors = np.asarray(out.priors)
    assert np.all(priors >= 0) and np.allclose(priors.sum(-1), 1.0, atol=1e-6)
    eig = np.linalg.eigvalsh(np.asarray(out.covariances, np.float64))
    assert np.all(eig > 0)
    assert np.all(np.isfinite(np.asarray(out.means)))
    # Bounded change: a mean moves by at most mean_scale per entry.
    if cfg.adapt_means and not (cfg.stable or cfg.adapt_attractor):
        assert np.abs(np.asarray(out.means - base.means)).max() <= cfg.mean_scale * (1 + 1e-5)


def test_scale_mode_scales_stds_by_bounded_factor():
    cfg = DeltaConfig(adapt_priors=False, adapt_means=False, cov_scale=0.2)
    base = _random_gmm(jax.random.key(3))
    out = apply_delta(base, jnp.ones(action_dim(3, 6, cfg)), cfg)
    ratio = np.sqrt(np.diagonal(np.asarray(out.covariances), axis1=1, axis2=2)
                    / np.diagonal(np.asarray(base.covariances), axis1=1, axis2=2))
    np.testing.assert_allclose(ratio, np.exp(0.2), rtol=1e-5)


def test_prior_shift_favours_pushed_component():
    cfg = DeltaConfig(adapt_means=False, adapt_covs=False, prior_scale=0.5)
    base = _random_gmm(jax.random.key(4))
    out = apply_delta(base, jnp.array([1.0, -1.0, -1.0]), cfg)
    assert out.priors[0] > base.priors[0] and out.priors[1] < base.priors[1]


def test_wrong_action_shape_is_clear():
    base = _random_gmm(jax.random.key(5))
    with pytest.raises(ValueError, match=r"action must have shape \(39,\)"):
        apply_delta(base, jnp.zeros(7), DeltaConfig())
    with pytest.raises(ValueError, match="cov_mode"):
        DeltaConfig(cov_mode="full")


def _seds_gmm(key, k=3, d=3):
    """A joint (x, xdot) mixture of a random stable SEDS model (positions ~ 5 cm)."""
    ks = jax.random.split(key, 6)
    eye = jnp.eye(d)

    def raw(rng, diag):  # well-conditioned factors: small off-diagonals, stds ~ softplus(diag)
        z = jax.random.normal(rng, (k, d, d))
        return 0.01 * z * (1 - eye) + (diag + 0.3 * z) * eye

    params = seds.SedsParams(
        logits=jax.random.normal(ks[0], (k,)), means=0.05 * jax.random.normal(ks[1], (k, d)),
        chol_raw=raw(ks[2], -3.0), b=jax.random.normal(ks[3], (k, d, d)),
        w=jax.random.normal(ks[4], (k, d, d)), noise_raw=raw(ks[5], -4.0),
        lyap_raw=jnp.zeros((d, d)))
    return seds.to_gmm(seds.constrain(params, 0.05))


def _actions(n, key, count=32):
    return jnp.concatenate([jax.random.uniform(key, (count, n), minval=-1, maxval=1),
                            jnp.ones((1, n)), -jnp.ones((1, n))])


def _shift(g, d):
    """g with every position mean moved by -d (brings an attractor at d back to the origin)."""
    return g.replace(means=g.means.at[:, :3].add(-d))


@pytest.mark.parametrize("cov_mode", ["scale", "cholesky"])
def test_stable_mode_keeps_seds_stability_for_any_action(cov_mode):
    base = _seds_gmm(jax.random.key(6))
    assert stability.check_stability(base, key=jax.random.key(0)).stable
    cfg = DeltaConfig(stable=True, adapt_attractor=True, cov_mode=cov_mode, mean_scale=0.03,
                      cov_scale=0.5, prior_scale=1.0, attractor_scale=0.02)
    n = action_dim(3, 6, cfg)
    for a in _actions(n, jax.random.key(7)):
        out = apply_delta(base, a, cfg)
        attractor = 0.02 * a[-3:]
        cond = gmr.condition(out, (0, 1, 2), (3, 4, 5))
        np.testing.assert_allclose(np.asarray(gmr.predict(cond, attractor)), 0.0, atol=1e-5)
        report = stability.check_stability(_shift(out, attractor), key=jax.random.key(1), offset_tol=1e-5)
        assert report.stable, str(report)
        # The linear maps are the base's: only where they act (the gating) changed.
        a_out, _, _ = stability.linear_maps(out)
        a_base, _, _ = stability.linear_maps(base)
        np.testing.assert_allclose(np.asarray(a_out), np.asarray(a_base), rtol=1e-3, atol=1e-3)


def test_free_mode_can_break_stability_where_stable_mode_cannot():
    base = _seds_gmm(jax.random.key(6))
    free = DeltaConfig(mean_scale=0.03)
    acts = _actions(action_dim(3, 6, free), jax.random.key(8))
    reports = [stability.check_stability(apply_delta(base, a, free), key=jax.random.key(1)) for a in acts]
    assert not all(r.stable for r in reports)  # moved velocity means: the origin is no equilibrium


def test_attractor_shift_moves_the_whole_field():
    base = _seds_gmm(jax.random.key(9))
    cfg = DeltaConfig(adapt_priors=False, adapt_means=False, adapt_covs=False, adapt_attractor=True,
                      attractor_scale=0.02)
    a = jnp.array([0.5, -1.0, 0.25])
    out = apply_delta(base, a, cfg)
    x = 0.05 * jax.random.normal(jax.random.key(10), (50, 3))
    f_base = jax.vmap(lambda q: gmr.predict(gmr.condition(base, (0, 1, 2), (3, 4, 5)), q))(x - 0.02 * a)
    f_out = jax.vmap(lambda q: gmr.predict(gmr.condition(out, (0, 1, 2), (3, 4, 5)), q))(x)
    np.testing.assert_allclose(np.asarray(f_out), np.asarray(f_base), rtol=1e-4, atol=1e-6)


def test_stable_action_layout_and_bad_scales():
    assert action_dim(3, 6, DeltaConfig(stable=True)) == 3 + 9 + 9
    assert action_dim(3, 6, DeltaConfig(stable=True, adapt_attractor=True)) == 24
    assert action_dim(3, 6, DeltaConfig(adapt_attractor=True)) == 42
    with pytest.raises(ValueError, match="even dimension"):
        action_dim(3, 5, DeltaConfig(stable=True))
    with pytest.raises(ValueError, match="attractor_scale must be >= 0, got -1"):
        DeltaConfig(attractor_scale=-1.0)
