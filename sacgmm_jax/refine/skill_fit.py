"""The skill SAC-GMM refines: a SEDS-fitted GMM over (x, xdot), x relative to the goal.

x = pose - (target + goal_offset), where `goal_offset` is the demos' mean final pose relative to
their target (the peg's inserted depth, the lever's end stop, ...), so the attractor sits at the
origin as SEDS needs. At control time the velocity is GMR of xdot on x under the (adapted)
mixture, evaluated at the pose relative to the *observed* target.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from sacgmm_jax._compat import full_float32
from sacgmm_jax.skill import gmm as gmm_lib
from sacgmm_jax.skill import gmr, seds


@dataclasses.dataclass(frozen=True)
class SkillConfig:
    n_components: int = 3
    objective: str = "mse"       # SEDS objective: "mse" | "likelihood"
    eps: float = 0.05            # contraction margin (1/s): eig(sym(A_k)) <= -eps
    max_iter: int = 300
    subsample: int = 2           # keep every n-th demo point
    n_demos: int = 20
    demo_seed: int = 0
    # independent SEDS fits (EM init + L-BFGS) from different keys; the lowest loss is kept: one
    # fit can stall in a poor optimum (on the lever's demos 0.61-0.86 against 0.36, the base GMM
    # 23-85% against 100% with the true target; BENCHMARKS.md, "The skill's fit restarts")
    fit_restarts: int = 5


@struct.dataclass
class Skill:
    """gmm: joint mixture over (x (3), xdot (3)); goal_offset: (3,) goal relative to the target."""

    gmm: gmm_lib.Gmm
    goal_offset: jax.Array

    @property
    def dim(self) -> int:
        return self.goal_offset.shape[-1]


def check_demos(demos: dict, dim: int = 3) -> None:
    """ValueError naming what is wrong with an env-demos dict (pose, velocity, length, target)."""
    for k in ("pose", "velocity", "length", "target"):
        if k not in demos:
            raise ValueError(f"demos lack key {k!r}; need pose, velocity, length, target")
    pose, vel, length, target = (np.asarray(demos[k]) for k in ("pose", "velocity", "length", "target"))
    if pose.ndim != 3 or pose.shape[-1] != dim:
        raise ValueError(f"demo poses must have shape (n, T, {dim}), got {pose.shape}")
    if vel.shape != pose.shape:
        raise ValueError(f"demo velocities must match poses {pose.shape}, got {vel.shape}")
    if target.shape != (pose.shape[0], dim):
        raise ValueError(f"demo targets must have shape ({pose.shape[0]}, {dim}), got {target.shape}")
    if length.shape != (pose.shape[0],) or np.any(length < 2) or np.any(length > pose.shape[1]):
        raise ValueError(f"demo lengths must be (n,) in [2, T={pose.shape[1]}], got {length}")
    if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(vel)) and np.all(np.isfinite(target))):
        raise ValueError("demos contain NaN or inf")


def fit_skill(key: jax.Array, demos: dict, cfg: SkillConfig) -> tuple[Skill, seds.SedsInfo]:
    """Fit the skill to env demos (as from `envs.expert_demos.collect_demos`): `cfg.fit_restarts`
    SEDS fits, the first from `key` and restart i from `fold_in(key, i)`, and the one with the
    lowest loss kept (ties: the earliest). Returns the skill and the kept fit's `SedsInfo`."""
    check_demos(demos)
    if not isinstance(cfg.fit_restarts, int) or cfg.fit_restarts < 1:
        raise ValueError(f"fit_restarts must be an integer >= 1, got {cfg.fit_restarts!r}")
    pose = np.asarray(demos["pose"], np.float64)
    vel = np.asarray(demos["velocity"], np.float64)
    length = np.asarray(demos["length"])
    target = np.asarray(demos["target"], np.float64)
    final = pose[np.arange(len(pose)), length - 1]
    goal_offset = np.mean(final - target, axis=0)
    x = pose - (target + goal_offset)[:, None, :]
    t = np.arange(pose.shape[1])
    mask = (t[None, :] < length[:, None]) & (t[None, :] % cfg.subsample == 0)
    options = dict(objective=cfg.objective, eps=cfg.eps, max_iter=cfg.max_iter)
    model, info = seds.fit_seds(key, x[mask], vel[mask], cfg.n_components, **options)
    if cfg.fit_restarts > 1:
        # the first fit unbatched, so that a one-restart config and a won first restart agree bitwise
        n = cfg.fit_restarts - 1
        keys = jax.vmap(jax.random.fold_in, in_axes=(None, 0))(key, jnp.arange(1, n + 1))
        tile = lambda a: np.broadcast_to(a, (n,) + a.shape)  # noqa: E731
        more, more_info = seds.fit_seds_batch(keys, tile(x[mask]), tile(vel[mask]), cfg.n_components, **options)
        losses = np.concatenate([[float(info.loss)], np.asarray(more_info.loss, np.float64)])
        best = int(np.argmin(np.where(np.isfinite(losses), losses, np.inf)))
        if best > 0:
            model, info = jax.tree.map(lambda a: a[best - 1], (more, more_info))
    return Skill(gmm=seds.to_gmm(model), goal_offset=jnp.asarray(goal_offset, jnp.float32)), info


@full_float32
def velocity(cond: gmr.Conditional, skill: Skill, pose: jax.Array, target: jax.Array) -> jax.Array:
    """GMR velocity (3,) at `pose` (3,) for an observed `target` (3,); cond from `condition`."""
    return gmr.predict(cond, pose - target - skill.goal_offset)


@full_float32
def condition(gmm: gmm_lib.Gmm) -> gmr.Conditional:
    """xdot | x conditioning of a joint (x, xdot) mixture, computed once per adaptation."""
    d = gmm.means.shape[-1] // 2
    return gmr.condition(gmm, tuple(range(d)), tuple(range(d, 2 * d)))
