"""SAC-GMM's action space: a bounded change of the base GMM's priors, means and covariances.

Every N control steps the SAC agent emits `a in [-1, 1]^action_dim`; `apply_delta(base, a, cfg)`
maps it to an adapted GMM. The change is always applied to the *base* mixture (not
cumulatively), so a zero action gives the base mixture back exactly.

- priors: log-priors shift by `prior_scale * a` and are renormalised (softmax), so they stay on
  the simplex with no clipping edge cases (the original clip-and-renormalise can divide by zero).
- means: `means + mean_scale * a` on every entry (or only the position part, `mean_dims`).
- covariances, acting on the Cholesky factor so they stay PSD by construction:
  `cov_mode="scale"` scales each std by exp(cov_scale * a) (K*D numbers, correlations kept);
  `cov_mode="cholesky"` right-multiplies L by a lower-triangular M with diagonal
  exp(cov_scale * a_diag) and off-diagonal cov_scale * a_off (K*D*(D+1)/2 numbers, full change).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp

from sacgmm_jax.gmm import Gmm


@dataclasses.dataclass(frozen=True)
class DeltaConfig:
    """Which parameters the agent adapts and by how much.

    The original code adapted priors (scale 0.1) and means (0.01 m) and never covariances.
    """

    adapt_priors: bool = True
    adapt_means: bool = True
    adapt_covs: bool = True
    prior_scale: float = 0.1   # max change of each log-prior before renormalising
    mean_scale: float = 0.01   # max change of each mean entry (m or m/s)
    cov_scale: float = 0.1     # max change of each log-std of the Cholesky diagonal
    cov_mode: str = "scale"    # "scale" | "cholesky"

    def __post_init__(self):
        if self.cov_mode not in ("scale", "cholesky"):
            raise ValueError(f"cov_mode must be 'scale' or 'cholesky', got {self.cov_mode!r}")


def action_dim(n_components: int, dim: int, cfg: DeltaConfig) -> int:
    """Size of the SAC action for a K-component mixture over R^dim."""
    n_cov = dim if cfg.cov_mode == "scale" else dim * (dim + 1) // 2
    return (n_components * cfg.adapt_priors + n_components * dim * cfg.adapt_means
            + n_components * n_cov * cfg.adapt_covs)


def apply_delta(base: Gmm, action: jax.Array, cfg: DeltaConfig, scales=None) -> Gmm:
    """Adapted mixture for one action.

    base: Gmm with K components over R^D; action: (action_dim(K, D, cfg),) in [-1, 1].
    scales: optional (prior_scale, mean_scale, cov_scale) as arrays, to sweep them under vmap;
    defaults to the config's values.
    """
    k, d = base.means.shape
    expected = action_dim(k, d, cfg)
    if action.shape != (expected,):
        raise ValueError(f"action must have shape ({expected},) for K={k}, D={d} and {cfg}, got {action.shape}")
    prior_scale, mean_scale, cov_scale = scales if scales is not None else (
        cfg.prior_scale, cfg.mean_scale, cfg.cov_scale)
    action = jnp.clip(action, -1.0, 1.0)
    i = 0
    log_priors, means, chol = base.log_priors, base.means, base.chol
    if cfg.adapt_priors:
        shifted = log_priors + prior_scale * action[i:i + k]
        # Renormalise relative to the base's own normaliser, so a zero action is exact.
        log_priors = shifted - (logsumexp(shifted) - logsumexp(log_priors))
        i += k
    if cfg.adapt_means:
        means = means + mean_scale * action[i:i + k * d].reshape(k, d)
        i += k * d
    if cfg.adapt_covs and cfg.cov_mode == "scale":
        scale = jnp.exp(cov_scale * action[i:i + k * d].reshape(k, d))
        # Scaling row j of L by s_j gives cov' = S cov S: same correlations, stds scaled by s.
        chol = chol * scale[:, :, None]
    elif cfg.adapt_covs:
        rows, cols = jnp.tril_indices(d)
        a = action[i:i + k * len(rows)].reshape(k, len(rows))
        vals = jnp.where(rows == cols, jnp.exp(cov_scale * a), cov_scale * a)
        m = jnp.zeros((k, d, d), chol.dtype).at[:, rows, cols].set(vals)
        # Product of lower-triangular factors with positive diagonals: still a valid Cholesky factor.
        chol = chol @ m
    return Gmm(log_priors=log_priors, means=means, chol=chol)
