import numpy as np
import jax
import jax.numpy as jnp
import pytest

from sacgmm_jax import gmm as gmm_lib
from sacgmm_jax.adapt import DeltaConfig, action_dim, apply_delta


def _random_gmm(key, k=3, d=6):
    k1, k2, k3 = jax.random.split(key, 3)
    a = jax.random.normal(k3, (k, d, d))
    covs = np.asarray(a @ jnp.swapaxes(a, -1, -2)) + 0.1 * np.eye(d)
    priors = np.asarray(jax.nn.softmax(jax.random.normal(k1, (k,))))
    return gmm_lib.from_arrays(priors, np.asarray(jax.random.normal(k2, (k, d))), covs)


CONFIGS = [DeltaConfig(), DeltaConfig(cov_mode="cholesky", cov_scale=0.5),
           DeltaConfig(adapt_covs=False), DeltaConfig(adapt_priors=False, adapt_means=False)]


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
    if cfg.adapt_means:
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
