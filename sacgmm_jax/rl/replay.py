"""Fixed-capacity ring replay buffer held on device as a pytree.

The buffer is plain arrays plus a write position and a fill count, so it lives inside
`jit`/`scan` and a training run with its own buffer can be vmapped over seeds. Leaves whose
spec dtype is uint8 (images, by `transition_spec`) store [0, 1] floats quantised to 256
levels, 4x smaller than float32, and come back as float32 from `sample`.
"""
from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """One transition, or a batch with a leading axis on every leaf.

    obs, next_obs: dict {"state": (S,), optional "image": (C, H, W)}.
    action: (A,); reward, terminated, truncated: ().
    terminated stops bootstrapping; truncated (time limit) only marks an episode boundary.
    label: optional (L,), a training target for the image latent only (`SacConfig.error_prediction`):
    kept out of obs, so that nothing which acts can read it.
    """

    obs: dict[str, jax.Array]
    action: jax.Array
    reward: jax.Array
    next_obs: dict[str, jax.Array]
    terminated: jax.Array
    truncated: jax.Array
    label: jax.Array | None = None


@struct.dataclass
class ReplayBuffer:
    """data: pytree with leaves (capacity, ...); position: () int32 next write slot;
    size: () int32 number of filled slots (<= capacity)."""

    data: Any
    position: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        return jax.tree.leaves(self.data)[0].shape[0]


def transition_spec(obs_spec: dict[str, Any], action_dim: int, label_dim: int = 0) -> Transition:
    """Per-transition ShapeDtypeStructs for `init`: images as uint8, the rest float32 / bool; a
    float32 (label_dim,) label with label_dim > 0."""
    if "state" not in obs_spec:
        raise ValueError(f"obs_spec needs a 'state' entry, got keys {sorted(obs_spec)}")
    if int(label_dim) < 0:
        raise ValueError(f"label_dim must be >= 0, got {label_dim}")
    obs = {
        k: jax.ShapeDtypeStruct(tuple(v.shape), jnp.uint8 if k == "image" else jnp.float32)
        for k, v in obs_spec.items()
    }
    scalar = jax.ShapeDtypeStruct((), jnp.float32)
    flag = jax.ShapeDtypeStruct((), jnp.bool_)
    return Transition(
        obs=obs,
        action=jax.ShapeDtypeStruct((int(action_dim),), jnp.float32),
        reward=scalar,
        next_obs=dict(obs),
        terminated=flag,
        truncated=flag,
        label=jax.ShapeDtypeStruct((int(label_dim),), jnp.float32) if label_dim else None,
    )


def init(capacity: int, spec: Any) -> ReplayBuffer:
    """Empty buffer with room for `capacity` items shaped like `spec` (a pytree of
    ShapeDtypeStructs, e.g. from `transition_spec`)."""
    if int(capacity) < 1:
        raise ValueError(f"capacity must be >= 1, got {capacity}")
    data = jax.tree.map(lambda s: jnp.zeros((int(capacity),) + tuple(s.shape), s.dtype), spec)
    return ReplayBuffer(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def memory_bytes(capacity: int, spec: Any) -> int:
    """Bytes `init(capacity, spec)` would allocate, computed without allocating."""
    shapes = jax.eval_shape(lambda: init(capacity, spec))
    return sum(math.prod(x.shape) * x.dtype.itemsize for x in jax.tree.leaves(shapes))


def _quantise(x: jax.Array) -> jax.Array:
    return jnp.round(jnp.clip(x, 0.0, 1.0) * 255.0).astype(jnp.uint8)


def add(buffer: ReplayBuffer, items: Any) -> ReplayBuffer:
    """Write a batch (leading axis n <= capacity on every leaf), wrapping around the end."""
    leaves = jax.tree.leaves(items)
    n = leaves[0].shape[0]
    cap = buffer.capacity
    if any(x.shape[0] != n for x in leaves):
        raise ValueError(f"all leaves of items need the same leading axis, got {[x.shape for x in leaves]}")
    if n > cap:
        raise ValueError(f"cannot add {n} items to a buffer of capacity {cap}")
    if jax.tree.structure(items) != jax.tree.structure(buffer.data):
        raise ValueError(
            f"items structure {jax.tree.structure(items)} does not match buffer {jax.tree.structure(buffer.data)}"
        )
    idx = (buffer.position + jnp.arange(n)) % cap

    def write(store, x):
        if x.shape[1:] != store.shape[1:]:
            raise ValueError(f"item shape {x.shape[1:]} does not match buffer slot shape {store.shape[1:]}")
        x = _quantise(x) if store.dtype == jnp.uint8 and x.dtype != jnp.uint8 else x.astype(store.dtype)
        return store.at[idx].set(x)

    data = jax.tree.map(write, buffer.data, items)
    return ReplayBuffer(data, (buffer.position + n) % cap, jnp.minimum(buffer.size + n, cap))


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Any:
    """`batch_size` items drawn uniformly with replacement from the filled slots.

    Filled slots are always 0 .. size-1 (writes start at slot 0 and wrap only when full).
    uint8 leaves come back as float32 in [0, 1]. An empty buffer returns slot 0 (zeros).
    """
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))

    def read(store):
        x = store[idx]
        return x.astype(jnp.float32) / 255.0 if store.dtype == jnp.uint8 else x

    return jax.tree.map(read, buffer.data)
