"""Rolling out a first-order dynamical system xdot = f(x) with `lax.scan`.

Single start point; batch over starts with `vmap(lambda x0: rollout(f, x0, ...))`.
"""
from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

_METHODS = ("euler", "rk4")


def clip_speed(v: jax.Array, max_speed) -> jax.Array:
    """Scale v (d,) down to norm `max_speed` when it is faster; direction is kept."""
    speed = jnp.linalg.norm(v)
    return v * jnp.minimum(1.0, max_speed / jnp.maximum(speed, jnp.finfo(v.dtype).tiny))


def rollout(
    velocity_fn: Callable[[jax.Array], jax.Array],
    x0: jax.Array,
    *,
    dt,
    n_steps: int,
    max_speed=None,
    method: str = "euler",
) -> jax.Array:
    """Integrate xdot = velocity_fn(x) from x0. x0 (d,) -> trajectory (n_steps + 1, d).

    dt: step (may be traced). n_steps: static. max_speed: optional norm limit applied to
    every velocity evaluation (as a robot's speed limit would). method: "euler" (what a
    velocity-controlled robot executes) or "rk4" (accurate integration of the field).
    """
    if method not in _METHODS:
        raise ValueError(f"unknown integration method {method!r}; choose one of {_METHODS}")
    if int(n_steps) != n_steps or n_steps < 0:
        raise ValueError(f"n_steps must be a non-negative integer, got {n_steps}")
    x0 = jnp.asarray(x0)
    if x0.ndim != 1:
        raise ValueError(f"x0 must have shape (d,), got {x0.shape}; vmap over several starts")

    def field(x):
        v = velocity_fn(x)
        return v if max_speed is None else clip_speed(v, max_speed)

    def euler(x):
        return x + dt * field(x)

    def rk4(x):
        k1 = field(x)
        k2 = field(x + 0.5 * dt * k1)
        k3 = field(x + 0.5 * dt * k2)
        k4 = field(x + dt * k3)
        return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    advance = euler if method == "euler" else rk4

    def step(x, _):
        x_next = advance(x)
        return x_next, x_next

    _, xs = jax.lax.scan(step, x0, None, length=int(n_steps))
    return jnp.concatenate([x0[None], xs], axis=0)
