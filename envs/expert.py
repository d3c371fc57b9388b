"""Scripted experts shared by the tasks: clipped proportional moves toward waypoints.

All functions are pure and act on single (3,) vectors; vmap from outside for batches.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def move_toward(pose: jax.Array, goal: jax.Array, gain: float, max_speed: float) -> jax.Array:
    """Velocity (3,) = gain (goal - pose), each axis clipped to +-max_speed."""
    return jnp.clip(gain * (goal - pose), -max_speed, max_speed)


def align_then_descend(
    pose: jax.Array,
    target: jax.Array,
    *,
    hover: float,
    depth: float,
    align_tol: float,
    gain: float,
    max_speed: float,
) -> jax.Array:
    """Insertion move: line up over `target` at `hover` above it, then go down to `depth` below.

    pose, target: (3,). While the horizontal error exceeds `align_tol` the vertical goal is the
    hover height; once aligned it is the bottom. Knocked out of line on the way down, it backs
    up to the hover height and tries again.
    Returns the velocity (3,).
    """
    aligned = jnp.linalg.norm(target[:2] - pose[:2]) <= align_tol
    goal_z = jnp.where(aligned, target[2] - depth, target[2] + hover)
    goal = jnp.concatenate([target[:2], goal_z[None]])
    return move_toward(pose, goal, gain, max_speed)
