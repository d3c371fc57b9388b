"""Expectation-maximisation for full-covariance Gaussian mixtures.

`fit_em_jit` is the pure, jitted core: weighted k-means++ seeding, a few Lloyd steps, then EM in
a `lax.while_loop` until the mean log-likelihood changes by less than `tol`, for several
restarts at once, keeping the best. Per-point weights (0 for padding) let data sets of
different lengths share one array, so `vmap` fits many data sets in one call.
`fit_em` / `fit_em_batch` validate on the host and then call the core.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax import lax
from jax.scipy.linalg import solve_triangular
from jax.scipy.special import logsumexp

from sacgmm_jax._compat import full_float32
from sacgmm_jax.skill.gmm import Gmm

_LLOYD_STEPS = 10  # k-means refinement of the seeds; EM does the rest


@struct.dataclass
class EmInfo:
    """Diagnostics of one fit (batched by `vmap` like the fit itself).

    log_likelihood:          () weighted mean log-likelihood of the returned mixture
    n_iter:                  () EM iterations of the chosen restart
    converged:               () bool, the chosen restart stopped on `tol` before `max_iter`
    restart_log_likelihoods: (R,) final mean log-likelihood of every restart
    """

    log_likelihood: jax.Array
    n_iter: jax.Array
    converged: jax.Array
    restart_log_likelihoods: jax.Array


def kmeans_plus_plus(key: jax.Array, x: jax.Array, weights: jax.Array, n_components: int) -> jax.Array:
    """Weighted k-means++ seeds. x (N, D), weights (N,) >= 0 -> centres (K, D).

    Points of weight 0 are never chosen.
    """
    keys = jax.random.split(key, n_components)
    log_w = jnp.log(weights)
    tiny = jnp.finfo(x.dtype).tiny  # keeps duplicates choosable when all distances are 0

    def sq_dist(c):
        return jnp.sum((x - c) ** 2, axis=-1)

    first = x[jax.random.categorical(keys[0], log_w)]
    centres = jnp.zeros((n_components, x.shape[-1]), x.dtype).at[0].set(first)

    def body(i, carry):
        centres, d2 = carry
        c = x[jax.random.categorical(keys[i], log_w + jnp.log(d2 + tiny))]
        return centres.at[i].set(c), jnp.minimum(d2, sq_dist(c))

    centres, _ = lax.fori_loop(1, n_components, body, (centres, sq_dist(first)))
    return centres


def _lloyd(x: jax.Array, weights: jax.Array, centres: jax.Array) -> jax.Array:
    """Weighted Lloyd steps; a centre that loses all its points stays where it is."""

    def step(_, centres):
        labels = jnp.argmin(jnp.sum((x[:, None] - centres[None]) ** 2, axis=-1), axis=-1)
        onehot = jax.nn.one_hot(labels, centres.shape[0], dtype=x.dtype) * weights[:, None]
        mass = onehot.sum(0)
        new = (onehot.T @ x) / jnp.maximum(mass, jnp.finfo(x.dtype).tiny)[:, None]
        return jnp.where(mass[:, None] > 0, new, centres)

    return lax.fori_loop(0, _LLOYD_STEPS, step, centres)


def _log_joint(gmm: Gmm, x: jax.Array) -> jax.Array:
    """log pi_k + log N(x_n | mu_k, Sigma_k). x (N, D) -> (N, K).

    `component_log_pdf` for all points at once: K small triangular inversions, then one
    batched product instead of N * K triangular solves.
    """
    d = x.shape[-1]
    eye = jnp.broadcast_to(jnp.eye(d, dtype=x.dtype), gmm.chol.shape)
    whiten = solve_triangular(gmm.chol, eye, lower=True)  # (K, D, D)
    z = jnp.einsum("kij,nkj->nki", whiten, x[:, None, :] - gmm.means[None])
    log_det = jnp.sum(jnp.log(jnp.diagonal(gmm.chol, axis1=-2, axis2=-1)), axis=-1)
    return gmm.log_priors - log_det - 0.5 * (jnp.sum(z * z, axis=-1) + d * jnp.log(2.0 * jnp.pi))


def _e_step(gmm: Gmm, x: jax.Array, weights: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(responsibilities (N, K), weighted mean log-likelihood ())."""
    joint = _log_joint(gmm, x)
    ll = logsumexp(joint, axis=-1)
    resp = jnp.exp(joint - ll[:, None])
    mean_ll = jnp.sum(jnp.where(weights > 0, weights * ll, 0.0)) / jnp.sum(weights)
    return resp, mean_ll


def _m_step(x: jax.Array, weights: jax.Array, resp: jax.Array, reg: jax.Array, fallback: Gmm) -> Gmm:
    """Weighted M-step with `reg` on the covariance diagonal.

    A component with (numerically) no responsibility keeps its `fallback` mean and
    covariance, so it never divides by zero or loses positive definiteness.
    """
    wr = resp * weights[:, None]  # (N, K)
    mass = wr.sum(0)  # (K,)
    alive = mass > 1e3 * jnp.finfo(x.dtype).eps * jnp.sum(weights)
    safe = jnp.where(alive, mass, 1.0)
    means = (wr.T @ x) / safe[:, None]
    diff = x[None] - means[:, None]  # (K, N, D)
    cov = jnp.einsum("kni,knj->kij", wr.T[:, :, None] * diff, diff) / safe[:, None, None]
    cov = cov + reg * jnp.eye(x.shape[-1], dtype=x.dtype)
    chol = jnp.linalg.cholesky(cov)
    keep = ~alive
    log_mass = jnp.log(jnp.maximum(mass, jnp.finfo(x.dtype).tiny))
    return Gmm(
        log_priors=log_mass - logsumexp(log_mass),
        means=jnp.where(keep[:, None], fallback.means, means),
        chol=jnp.where(keep[:, None, None], fallback.chol, chol),
    )


def _init(key: jax.Array, x: jax.Array, weights: jax.Array, n_components: int, reg: jax.Array) -> Gmm:
    """Mixture from hard k-means++ / Lloyd labels; empty clusters get the data covariance."""
    centres = _lloyd(x, weights, kmeans_plus_plus(key, x, weights, n_components))
    total = jnp.sum(weights)
    mu = (weights @ x) / total
    data_cov = jnp.einsum("n,ni,nj->ij", weights, x - mu, x - mu) / total
    data_cov = data_cov + reg * jnp.eye(x.shape[-1], dtype=x.dtype)
    fallback = Gmm(
        log_priors=jnp.zeros(n_components, x.dtype),
        means=centres,
        chol=jnp.broadcast_to(jnp.linalg.cholesky(data_cov), (n_components,) + data_cov.shape),
    )
    labels = jnp.argmin(jnp.sum((x[:, None] - centres[None]) ** 2, axis=-1), axis=-1)
    return _m_step(x, weights, jax.nn.one_hot(labels, n_components, dtype=x.dtype), reg, fallback)


def _run_one(key, x, weights, n_components, max_iter, tol, reg):
    """One restart: (Gmm, mean log-likelihood (), iterations (), converged ())."""
    gmm = _init(key, x, weights, n_components, reg)
    resp, ll = _e_step(gmm, x, weights)

    def cond(state):
        _, _, _, delta, it = state
        return (it < max_iter) & (jnp.abs(delta) > tol)

    def body(state):
        gmm, resp, ll, _, it = state
        new = _m_step(x, weights, resp, reg, gmm)
        new_resp, new_ll = _e_step(new, x, weights)
        return new, new_resp, new_ll, new_ll - ll, it + 1

    gmm, _, ll, delta, it = lax.while_loop(cond, body, (gmm, resp, ll, jnp.asarray(jnp.inf, x.dtype), jnp.asarray(0, jnp.int32)))
    return gmm, ll, it, jnp.abs(delta) <= tol


@functools.partial(jax.jit, static_argnames=("n_components", "n_restarts"))
@full_float32
def fit_em_jit(
    key: jax.Array,
    x: jax.Array,
    weights: jax.Array,
    n_components: int,
    n_restarts: int = 5,
    max_iter: int = 200,
    tol: float = 1e-6,
    reg: float = 1e-6,
) -> tuple[Gmm, EmInfo]:
    """Pure EM core (no validation). x (N, D), weights (N,) >= 0 with at least K positive.

    Runs `n_restarts` seeded fits in parallel and returns the one with the highest weighted
    mean log-likelihood (a NaN restart never wins). `max_iter`, `tol` and `reg` may be
    traced; `n_components` and `n_restarts` are static. `vmap` over key / x / weights fits many data sets at once.
    """
    keys = jax.random.split(key, n_restarts)
    max_iter = jnp.asarray(max_iter, jnp.int32)
    tol = jnp.asarray(tol, x.dtype)
    reg = jnp.asarray(reg, x.dtype)
    gmms, lls, iters, conv = jax.vmap(lambda k: _run_one(k, x, weights, n_components, max_iter, tol, reg))(keys)
    best = jnp.argmax(jnp.where(jnp.isnan(lls), -jnp.inf, lls))
    gmm = jax.tree.map(lambda a: a[best], gmms)
    return gmm, EmInfo(log_likelihood=lls[best], n_iter=iters[best], converged=conv[best], restart_log_likelihoods=lls)


def _check_inputs(x, weights, n_components, n_restarts, max_iter, tol, reg, batched: bool):
    """Host validation shared by `fit_em` and `fit_em_batch`; returns numpy (x, weights)."""
    want = 3 if batched else 2
    shape = "(B, N, D)" if batched else "(N, D)"
    x = np.asarray(x)
    if x.ndim != want:
        raise ValueError(f"data must have shape {shape}, got ndim {x.ndim} (shape {x.shape})")
    if not np.issubdtype(x.dtype, np.floating):
        x = x.astype(np.float32)
    if not np.all(np.isfinite(x)):
        raise ValueError("data contain NaN or inf")
    weights = np.ones(x.shape[:-1], x.dtype) if weights is None else np.asarray(weights)
    if weights.shape != x.shape[:-1]:
        raise ValueError(f"weights must have shape {x.shape[:-1]} to match data {x.shape}, got {weights.shape}")
    if not np.all(np.isfinite(weights)) or np.any(weights < 0):
        raise ValueError("weights must be finite and >= 0")
    if not isinstance(n_components, (int, np.integer)) or n_components < 1:
        raise ValueError(f"n_components must be an integer >= 1, got {n_components!r}")
    n_points = np.min(np.sum(weights > 0, axis=-1))
    if n_components > n_points:
        raise ValueError(f"n_components={n_components} is larger than the number of points ({n_points})")
    if not isinstance(n_restarts, (int, np.integer)) or n_restarts < 1:
        raise ValueError(f"n_restarts must be an integer >= 1, got {n_restarts!r}")
    if not isinstance(max_iter, (int, np.integer)) or max_iter < 0:
        raise ValueError(f"max_iter must be an integer >= 0, got {max_iter!r}")
    if not np.isfinite(tol) or tol < 0:
        raise ValueError(f"tol must be finite and >= 0, got {tol!r}")
    if not np.isfinite(reg) or reg < 0:
        raise ValueError(f"reg must be finite and >= 0, got {reg!r}")
    return x, weights


def fit_em(key, x, n_components, *, weights=None, n_restarts=5, max_iter=200, tol=1e-6, reg=1e-6):
    """Fit a K-component full-covariance GMM to x (N, D) by EM. -> (Gmm, EmInfo).

    weights (N,) >= 0 (default all 1; 0 marks padding). `tol` is on the change of the
    weighted mean log-likelihood per point. Validates on the host and raises ValueError for
    wrong ndim, NaN / inf, K < 1, K larger than the number of weighted points, reg < 0.
    The data's dtype is kept (float32 unless 64-bit mode is on).
    """
    x, weights = _check_inputs(x, weights, n_components, n_restarts, max_iter, tol, reg, batched=False)
    x = jnp.asarray(x)
    return fit_em_jit(key, x, jnp.asarray(weights, x.dtype), int(n_components), int(n_restarts), max_iter, tol, reg)


def fit_em_batch(keys, x, n_components, *, weights=None, n_restarts=5, max_iter=200, tol=1e-6, reg=1e-6):
    """`fit_em` for B data sets in one vmapped call: keys (B,), x (B, N, D), weights (B, N).

    Pad shorter data sets with any finite values of weight 0. Returns a batched Gmm and EmInfo.
    """
    x, weights = _check_inputs(x, weights, n_components, n_restarts, max_iter, tol, reg, batched=True)
    keys = jnp.asarray(keys)
    if keys.shape[:1] != x.shape[:1]:
        raise ValueError(f"need one key per data set: {x.shape[0]} data sets, keys of shape {keys.shape}")
    x = jnp.asarray(x)
    fit = functools.partial(
        fit_em_jit, n_components=int(n_components), n_restarts=int(n_restarts), max_iter=max_iter, tol=tol, reg=reg
    )
    return jax.vmap(fit)(keys, x, jnp.asarray(weights, x.dtype))
