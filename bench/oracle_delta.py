"""What the best SAC-GMM policy could reach: an oracle that knows the target's observation error.

Shifting every component's position mean by d = target_true - target_obs makes the adapted GMR
field equal the base field around the true target (GMR of xdot on x with means mu_x + d is
f(x - d)). The oracle plays exactly that action, clipped to the action box: with the default
`mean_scale` of 1 cm a noise draw beyond 1 cm on an axis is only partly corrected. This bounds
what a learned policy can do under a given delta scale, which is what to look at before blaming
the learning.

    python bench/oracle_delta.py --env lever --episodes 100
    python bench/oracle_delta.py --env peg --mean-scales 0.01 0.02 0.03
    python bench/oracle_delta.py --env lever --stable     # stable mode: the attractor moves
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from sacgmm_jax.refine import adapt, agents, trainer  # noqa: E402
from sacgmm_jax.experiment import run  # noqa: E402
from sacgmm_jax.refine import skill_fit as skill_lib  # noqa: E402


def oracle_action(state, k: int, dim: int, cfg: adapt.DeltaConfig, mean_scale: float) -> jax.Array:
    """(action_dim,) moving every position mean by the true target error (clipped to the box);
    with `cfg.adapt_attractor`, through the attractor shift (the action's last dim entries)."""
    err = state.info["target_true"] - state.obs["target"]
    a = jnp.zeros(adapt.action_dim(k, 2 * dim, cfg))
    if cfg.adapt_attractor:
        return a.at[-dim:].set(jnp.clip(err / cfg.attractor_scale, -1.0, 1.0))
    start = k * cfg.adapt_priors
    shift = jnp.zeros((k, 2 * dim)).at[:, :dim].set(jnp.clip(err / mean_scale, -1.0, 1.0))
    return a.at[start:start + k * 2 * dim].set(shift.reshape(-1))


def evaluate(program: trainer.Program, key: jax.Array, episodes: int, noise: float, mean_scale: float | None) -> float:
    """Success rate of `episodes` episodes; mean_scale None runs the base GMM."""
    env, spec, skill = program.env, program.spec, program.skill
    k, dim = skill.gmm.n_components, skill.dim
    scale = mean_scale or spec.delta.mean_scale
    delta = dataclasses.replace(spec.delta, mean_scale=scale, attractor_scale=scale)
    spec = dataclasses.replace(spec, delta=delta)
    base_cond = skill_lib.condition(skill.gmm)
    n_decisions = math.ceil(program.cfg.episode_steps / spec.window) + 1

    @jax.jit
    def one(key):
        s = env.reset(key, target_noise=jnp.float32(noise))

        def body(carry, _):
            s, success, done = carry
            a = oracle_action(s, k, dim, delta, delta.mean_scale)
            if mean_scale is None:
                a = jnp.zeros_like(a)
            s2, info = agents.decision(env, spec, skill, base_cond, s, a)
            return (s2, success | (~done & info["success"]), done | s2.done), None

        (_, success, _), _ = jax.lax.scan(body, (s, jnp.zeros((), bool), jnp.zeros((), bool)), None,
                                          length=n_decisions)
        return success

    succ = jax.vmap(one)(jax.random.split(key, episodes))
    return float(jnp.mean(succ.astype(jnp.float32)))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="lever", choices=["peg", "lever", "door"])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--noise", type=float, default=0.01)
    p.add_argument("--mean-scales", type=float, nargs="+", default=[0.01, 0.02, 0.03])
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--stable", action="store_true", help="stable mode: the oracle moves the attractor")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    delta = adapt.DeltaConfig(stable=args.stable, adapt_attractor=args.stable)
    cfg = trainer.TrainConfig(env=args.env, agent="sacgmm", sensor=False, noise=args.noise, delta=delta,
                              time_aware=False)
    program = run.prepare(cfg)
    key = jax.random.key(args.seed)
    rows = {"env": args.env, "stable": args.stable, "episodes": args.episodes, "noise": args.noise, "device": jax.devices()[0].device_kind}
    for name, noise, scale in ([("gmm, noise 0", 0.0, None), (f"gmm, noise {args.noise}", args.noise, None)]
                               + [(f"oracle, mean_scale {s}", args.noise, s) for s in args.mean_scales]):
        rate = evaluate(program, key, args.episodes, noise, scale)
        lo, hi = run.wilson_interval(round(rate * args.episodes), args.episodes)
        rows[name] = rate
        print(f"{name:28s} {100 * rate:5.1f}%  [{100 * lo:.0f}, {100 * hi:.0f}]", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
