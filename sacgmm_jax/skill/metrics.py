"""Accuracy measures of a dynamical system against demonstrations.

velocity_rmse:      sqrt(mean_t |f(x_t) - xdot_t|^2), in the data's velocity units.
lpvds_rmse:         mean_t sqrt(mean_i (f(x_t) - xdot_t)_i^2): the "RMSE" of the LPV-DS
                    evaluation scripts (ds-opt), the per-point RMS over dimensions averaged over
                    points; in d dims it is the mean error norm / sqrt(d). LASA results published
                    with that code (SEDS 6.34, LPV-DS 5.19 mm/s) use this measure.
seds_velocity_error: the e measure of Khansari-Zadeh & Billard (2011), mixing direction
                    error and relative speed error (dimensionless; 0 is perfect).
dtw_distance:       dynamic-time-warping distance between a reproduced and a demonstrated
                    path (sum of matched Euclidean distances), in the data's position units.
All take padding masks so they work on `Demos` arrays directly; batch with `vmap`.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def _masked_mean(values: jax.Array, mask: jax.Array) -> jax.Array:
    mask = mask.astype(values.dtype)
    return jnp.sum(values * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def velocity_rmse(pred: jax.Array, true: jax.Array, mask: jax.Array) -> jax.Array:
    """pred, true (N, d), mask (N,) -> () root-mean-square of the error norm."""
    return jnp.sqrt(_masked_mean(jnp.sum((pred - true) ** 2, axis=-1), mask))


def lpvds_rmse(pred: jax.Array, true: jax.Array, mask: jax.Array) -> jax.Array:
    """pred, true (N, d), mask (N,) -> () mean over points of the RMS over dimensions."""
    return _masked_mean(jnp.sqrt(jnp.mean((pred - true) ** 2, axis=-1)), mask)


def seds_velocity_error(pred, true, mask, *, r: float = 0.6, q: float = 0.4, speed_floor=None):
    """SEDS paper's e: mean_t sqrt(r (1 - cos(pred, true))^2 + q |pred - true|^2 / (|true|^2 + s^2)).

    pred, true (N, d), mask (N,) -> (). s = speed_floor (velocity units; default 5% of the
    rms demonstrated speed) keeps samples where the demo is at rest from dominating the mean.
    """
    if speed_floor is None:
        speed_floor = 0.05 * jnp.sqrt(_masked_mean(jnp.sum(true * true, axis=-1), mask))
    n_p = jnp.linalg.norm(pred, axis=-1)
    n_t = jnp.linalg.norm(true, axis=-1)
    tiny = jnp.finfo(pred.dtype).tiny
    cos = jnp.sum(pred * true, axis=-1) / jnp.maximum(n_p * n_t, tiny)
    cos = jnp.where(n_p * n_t > 0, cos, 0.0)
    rel = jnp.sum((pred - true) ** 2, axis=-1) / (n_t * n_t + speed_floor**2)
    return _masked_mean(jnp.sqrt(r * (1.0 - cos) ** 2 + q * rel), mask)


def dtw_distance(a: jax.Array, b: jax.Array, mask_a: jax.Array, mask_b: jax.Array) -> jax.Array:
    """DTW distance between paths a (Ta, d) and b (Tb, d) with masks (Ta,), (Tb,) -> ().

    Only the masked-in prefixes are matched (padding must be at the end). O(Ta * Tb).
    """
    big = jnp.asarray(jnp.finfo(a.dtype).max / 4, a.dtype)
    cost = jnp.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)  # (Ta, Tb)
    cost = jnp.where(mask_a[:, None] & mask_b[None, :], cost, 0.0)
    # Row i of the accumulated cost: D[i, j] = c[i, j] + min(D[i-1, j], D[i-1, j-1], D[i, j-1]).
    first = jnp.cumsum(cost[0])

    def row(prev, c):
        diag = jnp.concatenate([jnp.array([big], a.dtype), prev[:-1]])
        best_up = jnp.minimum(prev, diag)

        def cell(left, inputs):
            c_j, up_j = inputs
            val = c_j + jnp.minimum(up_j, left)
            return val, val

        _, cur = jax.lax.scan(cell, big, (c, best_up))
        return cur, cur

    _, rows = jax.lax.scan(row, first, cost[1:])
    acc = jnp.concatenate([first[None], rows], axis=0)  # (Ta, Tb)
    na = jnp.sum(mask_a) - 1
    nb = jnp.sum(mask_b) - 1
    return acc[na, nb]
