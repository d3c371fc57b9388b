"""The per-run numbers a sweep varies inside one compiled program.

A run's config splits in two: what changes shapes or code (env, agent, sensor, window, K,
network sizes, ...) is static and compiled in; the numbers below are arrays, so runs that
differ only in them are one `jax.vmap` of the same program. `seed` is not a field: it becomes
the run's PRNG key. A run without a sweep passes no settings and uses the config's values.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from sacgmm_jax.rl import sac

DELTA_SCALES = ("prior_scale", "mean_scale", "cov_scale", "attractor_scale")

# Config keys whose values may differ between the runs of one vmapped program.
VMAPPED_KEYS = ("seed", "noise", *(f"sac.{k}" for k in sac.HPARAM_NAMES), *(f"delta.{k}" for k in DELTA_SCALES))


@struct.dataclass
class RunSettings:
    """noise: () observed-target noise std (m); hparams: the agent's SacHparams;
    delta_scales: (prior, mean, cov, attractor) scales of SAC-GMM's change of the mixture, () each."""

    noise: jax.Array
    hparams: sac.SacHparams
    delta_scales: tuple[jax.Array, jax.Array, jax.Array, jax.Array]

    @classmethod
    def from_config(cls, cfg) -> "RunSettings":
        """A TrainConfig's values, as float32 arrays."""
        return cls(
            noise=jnp.asarray(cfg.noise, jnp.float32),
            hparams=sac.SacHparams.from_config(cfg.sac),
            delta_scales=tuple(jnp.asarray(getattr(cfg.delta, k), jnp.float32) for k in DELTA_SCALES),
        )


def stack(settings: list[RunSettings]) -> RunSettings:
    """One RunSettings with a leading run axis, for `vmap`."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *settings)
