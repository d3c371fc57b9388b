"""Gaussian mixture regression: p(y | x) of a joint `Gmm`, with the `gmr` package's semantics.

`condition` does all per-GMM work once (one Cholesky per component of the (in, out) block);
`predict` / `predict_cov` then cost a few small mat-vecs per component and query. Weights
are normalised in log space, so queries far from every component stay finite. Contractions
run at full float32 precision on every backend.
`predict_soa` is the same computation on a struct-of-arrays batch, written as scalar-by-row
arithmetic so XLA fuses the whole regression into one elementwise kernel.
"""
from __future__ import annotations

import functools
import operator

import jax
import jax.numpy as jnp
from flax import struct
from jax.scipy.linalg import solve_triangular

from sacgmm_jax.skill.gmm import HIGHEST, Gmm, check_indices


@struct.dataclass
class Conditional:
    """Everything a query of p(y | x) needs, for K components, Di inputs, Do outputs.

    in_mean:    (K, Di)     mu_i of each component
    whiten:     (K, Di, Di) lower-triangular inverse Cholesky of Sigma_ii: z = whiten (x - mu_i)
    log_norm:   (K,)        log pi_k + log N normaliser of the input marginal (-log det L_ii - Di/2 log 2pi)
    out_mean:   (K, Do)     mu_o
    regression: (K, Do, Di) Sigma_oi Sigma_ii^-1, so mean_k(x) = mu_o + regression (x - mu_i)
    cov_chol:   (K, Do, Do) Cholesky of Sigma_oo - Sigma_oi Sigma_ii^-1 Sigma_io
    in_idx, out_idx: static index tuples into the joint space.
    """

    in_mean: jax.Array
    whiten: jax.Array
    log_norm: jax.Array
    out_mean: jax.Array
    regression: jax.Array
    cov_chol: jax.Array
    in_idx: tuple[int, ...] = struct.field(pytree_node=False)
    out_idx: tuple[int, ...] = struct.field(pytree_node=False)

    @property
    def n_components(self) -> int:
        return self.in_mean.shape[-2]

    @property
    def dim_in(self) -> int:
        return len(self.in_idx)

    @property
    def dim_out(self) -> int:
        return len(self.out_idx)


def output_indices(dim: int, in_idx) -> tuple[int, ...]:
    """The joint dimensions not in `in_idx`, ascending (what `gmr.GMM.predict` returns)."""
    in_idx = check_indices(dim, in_idx, "in_idx")
    return tuple(i for i in range(dim) if i not in in_idx)


def condition(gmm: Gmm, in_idx, out_idx=None) -> Conditional:
    """Precompute p(y = joint[out_idx] | x = joint[in_idx]) for a `Gmm` over R^D.

    in_idx, out_idx: static sequences of distinct ints (in the order the query / output
    vectors use); out_idx defaults to the remaining dimensions, ascending. Dimensions in
    neither set are marginalised out. Raises ValueError for bad or overlapping indices.
    Safe under `jit`, `vmap` (over GMMs) and `grad`.
    """
    in_idx = check_indices(gmm.dim, in_idx, "in_idx")
    out_idx = check_indices(gmm.dim, output_indices(gmm.dim, in_idx) if out_idx is None else out_idx, "out_idx")
    overlap = sorted(set(in_idx) & set(out_idx))
    if overlap:
        raise ValueError(f"in_idx and out_idx share dimensions {overlap}")
    di = len(in_idx)
    order = jnp.asarray(in_idx + out_idx)
    cov = gmm.covariances[:, order][:, :, order]
    # One Cholesky of the (in, out) block gives all pieces: with L = [[L_ii, 0], [L_oi, L_oo]],
    # Sigma_oi Sigma_ii^-1 = L_oi L_ii^-1 and the conditional covariance is L_oo L_oo^T.
    chol = jnp.linalg.cholesky(cov)
    l_ii, l_oi, l_oo = chol[:, :di, :di], chol[:, di:, :di], chol[:, di:, di:]
    eye = jnp.broadcast_to(jnp.eye(di, dtype=chol.dtype), l_ii.shape)
    whiten = solve_triangular(l_ii, eye, lower=True)
    log_det = jnp.sum(jnp.log(jnp.diagonal(l_ii, axis1=-2, axis2=-1)), axis=-1)
    return Conditional(
        in_mean=gmm.means[:, order[:di]],
        whiten=whiten,
        log_norm=gmm.log_priors - log_det - 0.5 * di * jnp.log(2.0 * jnp.pi),
        out_mean=gmm.means[:, order[di:]],
        regression=jnp.matmul(l_oi, whiten, precision=HIGHEST),
        cov_chol=l_oo,
        in_idx=in_idx,
        out_idx=out_idx,
    )


def _check_query(cond: Conditional, x: jax.Array) -> None:
    if x.shape != (cond.dim_in,):
        raise ValueError(f"query must have shape ({cond.dim_in},) for in_idx {cond.in_idx}, got {x.shape}")


def _components(cond: Conditional, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(log posterior weights (K,), component conditional means (K, Do)) for one query (Di,)."""
    diff = x - cond.in_mean
    z = jnp.einsum("kij,kj->ki", cond.whiten, diff, precision=HIGHEST)
    log_w = cond.log_norm - 0.5 * jnp.sum(z * z, axis=-1)
    means = cond.out_mean + jnp.einsum("koi,ki->ko", cond.regression, diff, precision=HIGHEST)
    return jax.nn.log_softmax(log_w), means


def predict(cond: Conditional, x: jax.Array) -> jax.Array:
    """E[y | x] for one query. x (Di,) -> (Do,)."""
    _check_query(cond, x)
    log_w, means = _components(cond, x)
    return jnp.matmul(jnp.exp(log_w), means, precision=HIGHEST)


def predict_cov(cond: Conditional, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(E[y | x] (Do,), Cov[y | x] (Do, Do)) for one query x (Di,).

    The covariance of the conditional mixture (law of total covariance), as
    `gmr.GMM.condition(in_idx, x).to_mvn()`.
    """
    _check_query(cond, x)
    log_w, means = _components(cond, x)
    w = jnp.exp(log_w)
    mean = jnp.matmul(w, means, precision=HIGHEST)
    dev = means - mean
    within = jnp.matmul(cond.cov_chol, jnp.swapaxes(cond.cov_chol, -1, -2), precision=HIGHEST)
    cov = (jnp.einsum("k,kij->ij", w, within, precision=HIGHEST)
           + jnp.einsum("k,ki,kj->ij", w, dev, dev, precision=HIGHEST))
    return mean, cov


def conditional_gmm(cond: Conditional, x: jax.Array) -> Gmm:
    """The conditional mixture p(y | x) over R^Do, as `gmr.GMM.condition(in_idx, x)`. x (Di,)."""
    _check_query(cond, x)
    log_w, means = _components(cond, x)
    return Gmm(log_priors=log_w, means=means, chol=cond.cov_chol)


def regress(gmm: Gmm, in_idx, x: jax.Array, out_idx=None) -> jax.Array:
    """Batch GMR like `gmr.GMM.predict(in_idx, X)`: X (Q, Di) -> (Q, Do).

    out_idx defaults to the dimensions not in in_idx, ascending (gmr's output order).
    """
    cond = condition(gmm, in_idx, out_idx)
    if x.ndim != 2 or x.shape[1] != cond.dim_in:
        raise ValueError(f"queries must have shape (Q, {cond.dim_in}) for in_idx {cond.in_idx}, got {x.shape}")
    return jax.vmap(predict, in_axes=(None, 0))(cond, x)


def predict_soa(cond: Conditional, x: jax.Array) -> jax.Array:
    """E[y | x] for a struct-of-arrays batch: x (Di, Q) -> (Do, Q), same numbers as `predict`.

    The K, Di, Do loops are unrolled in Python into scalar-times-row operations, so under
    `jit` XLA fuses everything into one elementwise kernel that reads x once and writes the
    output once (no (Q, K, ...) intermediates in memory). Meant for small K and D.
    """
    if x.ndim != 2 or x.shape[0] != cond.dim_in:
        raise ValueError(f"queries must have shape ({cond.dim_in}, Q) for in_idx {cond.in_idx}, got {x.shape}")
    add = functools.partial(functools.reduce, operator.add)
    rows = [x[i] for i in range(cond.dim_in)]
    log_w, means = [], []
    for k in range(cond.n_components):
        diff = [rows[i] - cond.in_mean[k, i] for i in range(cond.dim_in)]
        # whiten is lower-triangular: skip the structural zeros.
        z = [add(cond.whiten[k, i, j] * diff[j] for j in range(i + 1)) for i in range(cond.dim_in)]
        log_w.append(cond.log_norm[k] - 0.5 * add(zi * zi for zi in z))
        means.append([
            cond.out_mean[k, o] + add(cond.regression[k, o, i] * diff[i] for i in range(cond.dim_in))
            for o in range(cond.dim_out)
        ])
    top = functools.reduce(jnp.maximum, log_w)
    w = [jnp.exp(lw - top) for lw in log_w]
    inv_total = 1.0 / add(w)
    return jnp.stack([
        add(w[k] * means[k][o] for k in range(cond.n_components)) * inv_total for o in range(cond.dim_out)
    ])
