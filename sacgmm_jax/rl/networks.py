"""Actor and critic networks for SAC, and the tanh-squashed Gaussian they parameterise.

Modules act on the last axis and accept any leading batch shape, so the same parameters
serve one observation or a batch of them. The Gaussian helpers are pure functions of
(mean, log_std) so the losses and the tests can use them without a module.
"""
from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp
from flax import linen as nn

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "relu": nn.relu,
    "elu": nn.elu,
    "silu": nn.silu,
    "tanh": jnp.tanh,
}


def activation(name: str) -> Callable[[jax.Array], jax.Array]:
    """Activation function by name: one of `ACTIVATIONS`."""
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; valid: {sorted(ACTIVATIONS)}")
    return ACTIVATIONS[name]


class Mlp(nn.Module):
    """Dense layers of widths `hidden` (each optionally LayerNorm-ed before its activation), then a
    linear layer of width `out_dim`."""

    hidden: Sequence[int]
    out_dim: int
    activation: str = "relu"
    layer_norm: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = activation(self.activation)
        for width in self.hidden:
            x = nn.Dense(width)(x)
            x = act(nn.LayerNorm()(x) if self.layer_norm else x)
        return nn.Dense(self.out_dim)(x)


class GaussianActor(nn.Module):
    """Pre-squash Gaussian policy head: state (..., S) -> mean, log_std, each (..., A).

    log_std is clipped to [log_std_min, log_std_max] so the policy can neither collapse to
    a point (log-prob blows up) nor spread without bound.
    """

    action_dim: int
    hidden: Sequence[int] = (256, 256)
    activation: str = "relu"
    log_std_min: float = -20.0
    log_std_max: float = 2.0

    @nn.compact
    def __call__(self, state: jax.Array) -> tuple[jax.Array, jax.Array]:
        out = Mlp(self.hidden, 2 * self.action_dim, self.activation)(state)
        mean, log_std = jnp.split(out, 2, axis=-1)
        return mean, jnp.clip(log_std, self.log_std_min, self.log_std_max)


class TwinCritic(nn.Module):
    """`n_critics` independent Q networks: (state (..., S), action (..., A)) -> (n_critics, ...).

    The copies are one vmapped module (stacked parameters), so both run as one batched matmul.
    layer_norm bounds the critic's extrapolation to unseen actions (as in RLPD, Ball et al. 2023):
    with sparse rewards and few data, plain critics ran far above the largest possible return.
    """

    hidden: Sequence[int] = (256, 256)
    activation: str = "relu"
    n_critics: int = 2
    layer_norm: bool = False

    @nn.compact
    def __call__(self, state: jax.Array, action: jax.Array) -> jax.Array:
        ensemble = nn.vmap(
            Mlp,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None,
            out_axes=0,
            axis_size=self.n_critics,
        )
        q = ensemble(self.hidden, 1, self.activation, self.layer_norm)(jnp.concatenate([state, action], axis=-1))
        return q[..., 0]


def _log_one_minus_tanh_sq(u: jax.Array) -> jax.Array:
    """log(1 - tanh(u)^2) without cancellation for large |u|."""
    return 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))


def tanh_gaussian_log_prob(u: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """log density of a = tanh(u), u ~ N(mean, exp(log_std)^2), evaluated at pre-squash u.

    u, mean, log_std: (..., A). Returns (...): sum over the action axis of
    log N(u; mean, std) - log(1 - tanh(u)^2).
    """
    z = (u - mean) * jnp.exp(-log_std)
    log_normal = -0.5 * z**2 - log_std - 0.5 * jnp.log(2.0 * jnp.pi)
    return jnp.sum(log_normal - _log_one_minus_tanh_sq(u), axis=-1)


def sample_tanh_gaussian(
    key: jax.Array, mean: jax.Array, log_std: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Reparameterised sample. mean, log_std: (..., A) -> action (..., A) in (-1, 1), log_prob (...)."""
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
    return jnp.tanh(u), tanh_gaussian_log_prob(u, mean, log_std)
