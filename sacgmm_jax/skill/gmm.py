"""Gaussian mixture over a joint space, kept PSD by construction.

A `Gmm` holds log-priors, means and lower Cholesky factors of the covariances, so any
parameter value is a valid mixture. All functions are pure and shape-polymorphic only in
the ways their docstrings say; batch axes (over points, over mixtures) come from `vmap`.
`from_arrays` and `validate` check on the host and raise ValueError; the rest is jittable.
"""
from __future__ import annotations

import operator

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.scipy.special import logsumexp
from jax.scipy.linalg import solve_triangular

# Full float32 contractions: at these sizes TF32 (the GPU default) saves nothing and visibly
# perturbs the regression (BENCHMARKS.md, "Float32 precision on the GPU").
HIGHEST = jax.lax.Precision.HIGHEST


@struct.dataclass
class Gmm:
    """K-component Gaussian mixture over R^D.

    log_priors: (K,) log mixing weights (normalised: logsumexp == 0).
    means:      (K, D)
    chol:       (K, D, D) lower-triangular, positive diagonal; cov_k = chol_k chol_k^T.
    """

    log_priors: jax.Array
    means: jax.Array
    chol: jax.Array

    @property
    def n_components(self) -> int:
        return self.means.shape[-2]

    @property
    def dim(self) -> int:
        return self.means.shape[-1]

    @property
    def priors(self) -> jax.Array:
        return jnp.exp(self.log_priors)

    @property
    def covariances(self) -> jax.Array:
        return jnp.matmul(self.chol, jnp.swapaxes(self.chol, -1, -2), precision=HIGHEST)


def _check_shapes(priors, means, covariances) -> tuple[int, int]:
    if means.ndim != 2:
        raise ValueError(f"means must have shape (K, D), got {means.shape}")
    k, d = means.shape
    if priors.shape != (k,):
        raise ValueError(f"priors must have shape ({k},) to match means {means.shape}, got {priors.shape}")
    if covariances.shape != (k, d, d):
        raise ValueError(
            f"covariances must have shape ({k}, {d}, {d}) to match means {means.shape}, "
            f"got {covariances.shape}"
        )
    return k, d


def from_arrays(priors, means, covariances, dtype=None) -> Gmm:
    """Build a `Gmm` from plain arrays (the `gmr` package's convention).

    priors (K,), means (K, D), covariances (K, D, D). Validates on the host: priors must be
    finite, >= 0 and sum to 1 (within 1e-6); covariances symmetric positive definite.
    Raises ValueError naming the offending component otherwise. Not for use under `jit`;
    inside traced code build `Gmm` directly.
    """
    priors = np.asarray(priors, dtype=np.float64)
    means = np.asarray(means, dtype=np.float64)
    covariances = np.asarray(covariances, dtype=np.float64)
    _check_shapes(priors, means, covariances)
    for name, a in (("priors", priors), ("means", means), ("covariances", covariances)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} contain NaN or inf")
    if np.any(priors < 0) or abs(priors.sum() - 1.0) > 1e-6:
        raise ValueError(f"priors must be >= 0 and sum to 1, got {priors} (sum {priors.sum()})")
    chols = []
    for k, c in enumerate(covariances):
        if not np.allclose(c, c.T, rtol=1e-6, atol=1e-9 * max(1.0, np.abs(c).max())):
            raise ValueError(f"covariance of component {k} is not symmetric")
        try:
            chols.append(np.linalg.cholesky(0.5 * (c + c.T)))
        except np.linalg.LinAlgError:
            eig = np.linalg.eigvalsh(0.5 * (c + c.T)).min()
            raise ValueError(
                f"covariance of component {k} is not positive definite (min eigenvalue {eig:.3g})"
            ) from None
    dtype = dtype or jnp.asarray(0.0).dtype
    with np.errstate(divide="ignore"):
        log_priors = np.log(priors)
    return Gmm(
        log_priors=jnp.asarray(log_priors, dtype),
        means=jnp.asarray(means, dtype),
        chol=jnp.asarray(np.stack(chols), dtype),
    )


def to_arrays(gmm: Gmm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(priors (K,), means (K, D), covariances (K, D, D)) as numpy arrays."""
    return np.asarray(gmm.priors), np.asarray(gmm.means), np.asarray(gmm.covariances)


def from_gmr(model, dtype=None) -> Gmm:
    """From a `gmr.GMM` (the reference package)."""
    return from_arrays(model.priors, model.means, model.covariances, dtype=dtype)


def to_gmr(gmm: Gmm, random_state=None):
    """To a `gmr.GMM` (needs the optional `gmr` package)."""
    from gmr import GMM as _GmrGMM

    priors, means, covs = to_arrays(gmm)
    return _GmrGMM(
        n_components=len(priors), priors=priors, means=means, covariances=covs,
        random_state=random_state,
    )


def component_log_pdf(gmm: Gmm, x: jax.Array) -> jax.Array:
    """log N(x | mu_k, Sigma_k) for every component. x (D,) -> (K,).

    Uses triangular solves, so it stays finite far from every component.
    """
    diff = x[None, :] - gmm.means  # (K, D)
    z = jax.vmap(lambda L, v: solve_triangular(L, v, lower=True))(gmm.chol, diff)
    maha = jnp.sum(z * z, axis=-1)
    log_det = 2.0 * jnp.sum(jnp.log(jnp.diagonal(gmm.chol, axis1=-2, axis2=-1)), axis=-1)
    d = gmm.means.shape[-1]
    return -0.5 * (maha + log_det + d * jnp.log(2.0 * jnp.pi))


def log_pdf(gmm: Gmm, x: jax.Array) -> jax.Array:
    """log p(x) of the mixture. x (D,) -> ()."""
    return logsumexp(gmm.log_priors + component_log_pdf(gmm, x))


def log_responsibilities(gmm: Gmm, x: jax.Array) -> jax.Array:
    """log p(k | x). x (D,) -> (K,), normalised with log-sum-exp."""
    joint = gmm.log_priors + component_log_pdf(gmm, x)
    return joint - logsumexp(joint)


def responsibilities(gmm: Gmm, x: jax.Array) -> jax.Array:
    """p(k | x). x (D,) -> (K,)."""
    return jnp.exp(log_responsibilities(gmm, x))


def validate(gmm: Gmm) -> Gmm:
    """Check a `Gmm` on the host and return it unchanged.

    Shapes must be log_priors (K,), means (K, D), chol (K, D, D); all finite; priors
    normalised (|logsumexp(log_priors)| <= 1e-5); each chol lower-triangular with a positive
    diagonal. Raises ValueError naming the bad field. Not for use under `jit`.
    """
    log_priors, means, chol = (np.asarray(a, dtype=np.float64) for a in (gmm.log_priors, gmm.means, gmm.chol))
    if means.ndim != 2:
        raise ValueError(f"means must have shape (K, D), got {means.shape}")
    k, d = means.shape
    if log_priors.shape != (k,):
        raise ValueError(f"log_priors must have shape ({k},) to match means {means.shape}, got {log_priors.shape}")
    if chol.shape != (k, d, d):
        raise ValueError(f"chol must have shape ({k}, {d}, {d}) to match means {means.shape}, got {chol.shape}")
    if np.any(np.isnan(log_priors)) or np.any(log_priors == np.inf):
        raise ValueError(f"log_priors contain NaN or +inf: {log_priors}")
    for name, a in (("means", means), ("chol", chol)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} contain NaN or inf")
    total = np.logaddexp.reduce(log_priors)
    if abs(total) > 1e-5:
        raise ValueError(f"priors must sum to 1, got sum {np.exp(total):.6g}")
    if np.any(np.triu(chol, 1) != 0):
        bad = int(np.argmax(np.any(np.triu(chol, 1) != 0, axis=(1, 2))))
        raise ValueError(f"chol of component {bad} is not lower-triangular")
    diag = np.diagonal(chol, axis1=-2, axis2=-1)
    if np.any(diag <= 0):
        bad = int(np.argmax(np.any(diag <= 0, axis=1)))
        raise ValueError(f"chol of component {bad} has a non-positive diagonal {diag[bad]} (not PSD)")
    return gmm


def check_indices(dim: int, idx, name: str = "indices") -> tuple[int, ...]:
    """Normalise an index set into R^dim to a tuple of ints, or raise ValueError.

    Indices must be integers in [0, dim) without repeats and at least one of them.
    """
    if isinstance(idx, (int, np.integer)):
        idx = (idx,)
    try:
        idx = tuple(operator.index(i) for i in idx)
    except TypeError:
        raise ValueError(f"{name} must be integers, got {idx!r}") from None
    if not idx:
        raise ValueError(f"{name} must not be empty")
    bad = [i for i in idx if not 0 <= i < dim]
    if bad:
        raise ValueError(f"{name} {bad} out of range for dimension {dim}")
    if len(set(idx)) != len(idx):
        raise ValueError(f"{name} {idx} contain repeats")
    return idx


def marginal(gmm: Gmm, idx) -> Gmm:
    """Marginal mixture over the joint dimensions `idx` (static, in that order).

    Gmm over R^D -> Gmm over R^len(idx); priors unchanged. Works under `jit`, `vmap`, `grad`
    (the Cholesky factor of the kept block is recomputed).
    """
    idx = check_indices(gmm.dim, idx)
    sel = jnp.asarray(idx)
    cov = gmm.covariances[:, sel][:, :, sel]
    return Gmm(log_priors=gmm.log_priors, means=gmm.means[:, sel], chol=jnp.linalg.cholesky(cov))


def sample(gmm: Gmm, key: jax.Array, n: int) -> jax.Array:
    """n samples from the mixture. -> (n, D). n is static."""
    key_comp, key_noise = jax.random.split(key)
    comp = jax.random.categorical(key_comp, gmm.log_priors, shape=(n,))
    eps = jax.random.normal(key_noise, (n, gmm.dim), dtype=gmm.means.dtype)
    return gmm.means[comp] + jnp.einsum("nij,nj->ni", gmm.chol[comp], eps, precision=HIGHEST)
