"""The losses of soft actor-critic as pure functions of arrays (no networks, no state).

`sac.update` evaluates the networks and hands the results to these; a reader finds each loss
here without reading the update.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp


def td_target(reward, terminated, next_q, next_log_prob, alpha, gamma) -> jax.Array:
    """Soft Bellman target r + gamma (1 - terminated) (min Q_targ(s', a') - alpha log pi(a'|s')).

    All (B,) (alpha, gamma scalars). Truncated transitions are not terminated, so they bootstrap.
    """
    not_done = 1.0 - terminated.astype(reward.dtype)
    return reward + gamma * not_done * (next_q - alpha * next_log_prob)


def critic_loss(q: jax.Array, target: jax.Array) -> jax.Array:
    """Sum over critics of the mean squared TD error. q: (n_critics, B), target: (B,)."""
    return jnp.sum(jnp.mean((q - target) ** 2, axis=-1))


def actor_loss(log_prob: jax.Array, q_pi: jax.Array, alpha) -> jax.Array:
    """E[alpha log pi(a|s) - min Q(s, a)] over the batch, a ~ pi(.|s) reparameterised."""
    return jnp.mean(alpha * log_prob - q_pi)


def alpha_loss(log_alpha: jax.Array, log_prob: jax.Array, target_entropy: float) -> jax.Array:
    """log_alpha * (entropy - target): descending it raises alpha when entropy is below target."""
    entropy = -jnp.mean(log_prob)
    return log_alpha * jax.lax.stop_gradient(entropy - target_entropy)


def polyak(target, online, tau) -> Any:
    """target <- tau * online + (1 - tau) * target, leaf by leaf."""
    return jax.tree.map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)
