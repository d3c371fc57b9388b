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
- attractor (`adapt_attractor`, off by default): every position mean moves by the same
  `attractor_scale * a` (d numbers), which moves the whole field: GMR of the shifted mixture at x
  is the base field at x - shift.

`stable=True` (beyond the paper; its stated future work) changes the SEDS parameters instead of
the joint mixture, so the adapted field stays globally asymptotically stable. A SEDS mixture
over (x, xdot) is f(x) = sum_k h_k(x) A_k x with sym(A_k) negative definite: here the priors,
position means mu_k and position covariances Sigma_k (the gating h_k) change as above, while
each A_k = Sigma_xdotx Sigma_k^-1 and the conditional noise are kept, the velocity means follow
(mu_xdot_k = A_k mu_k) and Sigma_xdotx = A_k Sigma_k is recomputed. The only equilibrium is
then the attractor, so the adapted system is f(x) = sum_k h'_k(x) A_k (x - shift), stable at x =
shift for every action; with `adapt_attractor` the agent can move that point (this is where a
correction of the target's observation error goes), without it only the path to it changes.
"""
from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
from jax.scipy.linalg import solve_triangular
from jax.scipy.special import logsumexp

from sacgmm_jax._compat import full_float32
from sacgmm_jax.skill.gmm import Gmm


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
    adapt_attractor: bool = False
    attractor_scale: float = 0.02  # max shift of the attractor per axis (m)
    stable: bool = False       # change the SEDS parameters (provably stable; module docstring)

    def __post_init__(self):
        if self.cov_mode not in ("scale", "cholesky"):
            raise ValueError(f"cov_mode must be 'scale' or 'cholesky', got {self.cov_mode!r}")
        for name in ("prior_scale", "mean_scale", "cov_scale", "attractor_scale"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


def _adapted_dims(dim: int, cfg: DeltaConfig) -> int:
    """How many of the joint dimensions the means and covariances change (stable: positions)."""
    if cfg.stable or cfg.adapt_attractor:
        if dim % 2:
            raise ValueError(f"stable / attractor modes need a joint (x, xdot) mixture of even dimension, got {dim}")
    return dim // 2 if cfg.stable else dim


def _section_sizes(n_components: int, dim: int, cfg: DeltaConfig) -> list[int]:
    """Action entries for (priors, means, covariances, attractor), in that order."""
    m = _adapted_dims(dim, cfg)
    n_cov = m if cfg.cov_mode == "scale" else m * (m + 1) // 2
    return [n_components * cfg.adapt_priors, n_components * m * cfg.adapt_means,
            n_components * n_cov * cfg.adapt_covs, dim // 2 * cfg.adapt_attractor]


def action_dim(n_components: int, dim: int, cfg: DeltaConfig) -> int:
    """Size of the SAC action for a K-component mixture over R^dim (dim = 2d for (x, xdot))."""
    return sum(_section_sizes(n_components, dim, cfg))


@full_float32
def _cov_factor(chol: jax.Array, a: jax.Array, cfg: DeltaConfig, cov_scale) -> jax.Array:
    """Changed Cholesky factors (K, m, m) of `chol` for the covariance part `a` of the action."""
    k, m, _ = chol.shape
    if cfg.cov_mode == "scale":
        # Scaling row j of L by s_j gives cov' = S cov S: same correlations, stds scaled by s.
        return chol * jnp.exp(cov_scale * a.reshape(k, m))[:, :, None]
    rows, cols = jnp.tril_indices(m)
    a = a.reshape(k, len(rows))
    vals = jnp.where(rows == cols, jnp.exp(cov_scale * a), cov_scale * a)
    factor = jnp.zeros((k, m, m), chol.dtype).at[:, rows, cols].set(vals)
    # Product of lower-triangular factors with positive diagonals: still a valid Cholesky factor.
    return chol @ factor


@full_float32
def apply_delta(base: Gmm, action: jax.Array, cfg: DeltaConfig, scales=None) -> Gmm:
    """Adapted mixture for one action.

    base: Gmm with K components over R^D (for `stable` / `adapt_attractor`, D = 2d over
    (x, xdot), and for `stable` a SEDS mixture, e.g. `skill.gmm`); action:
    (action_dim(K, D, cfg),) in [-1, 1]. scales: optional (prior, mean, cov, attractor) scales
    as arrays, to sweep them under vmap; defaults to the config's values.
    """
    k, dim = base.means.shape
    expected = action_dim(k, dim, cfg)
    if action.shape != (expected,):
        raise ValueError(f"action must have shape ({expected},) for K={k}, D={dim} and {cfg}, got {action.shape}")
    prior_scale, mean_scale, cov_scale, attractor_scale = scales if scales is not None else (
        cfg.prior_scale, cfg.mean_scale, cfg.cov_scale, cfg.attractor_scale)
    action = jnp.clip(action, -1.0, 1.0)
    m = _adapted_dims(dim, cfg)
    sizes = _section_sizes(k, dim, cfg)[:-1]
    a_priors, a_means, a_covs, a_attr = jnp.split(action, list(itertools.accumulate(sizes)))
    log_priors, means, chol = base.log_priors, base.means, base.chol
    if cfg.adapt_priors:
        shifted = log_priors + prior_scale * a_priors
        # Renormalise relative to the base's own normaliser, so a zero action is exact.
        log_priors = shifted - (logsumexp(shifted) - logsumexp(log_priors))
    if not cfg.stable:
        if cfg.adapt_means:
            means = means + mean_scale * a_means.reshape(k, dim)
        if cfg.adapt_covs:
            chol = _cov_factor(chol, a_covs, cfg, cov_scale)
    else:
        d = m
        lx, c = chol[:, :d, :d], chol[:, d:, :d]
        # A_k = Sigma_xdotx Sigma_x^-1 = C Lx^-1 for the joint factor [[Lx, 0], [C, Le]].
        a_mat = jnp.swapaxes(solve_triangular(jnp.swapaxes(lx, -1, -2), jnp.swapaxes(c, -1, -2), lower=False), -1, -2)
        mu_x = means[:, :d]
        if cfg.adapt_means:
            mu_x = mu_x + mean_scale * a_means.reshape(k, d)
        lx_new = _cov_factor(lx, a_covs, cfg, cov_scale) if cfg.adapt_covs else lx
        # Written as base + A (change), so a zero action reproduces the base bit for bit.
        mu_v = means[:, d:] + jnp.einsum("kij,kj->ki", a_mat, mu_x - means[:, :d])
        means = jnp.concatenate([mu_x, mu_v], axis=-1)
        chol = chol.at[:, :d, :d].set(lx_new).at[:, d:, :d].set(c + a_mat @ (lx_new - lx))
    if cfg.adapt_attractor:
        d = dim // 2
        means = means.at[:, :d].add(attractor_scale * a_attr[None, :])
    return Gmm(log_priors=log_priors, means=means, chol=chol)
