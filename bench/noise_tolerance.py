"""How far off the observed target may be: the base GMM's success against a fixed target error.

Each episode's observed target is the true one displaced by a fixed offset along one axis (and
then, for comparison, by N(0, sigma) noise on one axis only or on all three). The profile says
which axis's error the task tolerates least, which is what the 1 cm observation noise of the
paper's setup meets.

    python bench/noise_tolerance.py --env lever --episodes 128
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from sacgmm_jax.refine import agents, trainer  # noqa: E402
from sacgmm_jax.experiment import config, run  # noqa: E402
from sacgmm_jax.refine import skill_fit as skill_lib  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="lever", choices=["peg", "lever", "door"])
    p.add_argument("--episodes", type=int, default=128)
    p.add_argument("--offsets-mm", type=float, nargs="+", default=[-15, -10, -5, 5, 10, 15])
    p.add_argument("--sigma", type=float, default=0.01)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a TrainConfig override, e.g. skill.n_components=5")
    p.add_argument("--with-noise", action="store_true",
                   help="also each offset on top of N(0, sigma) on every axis: whether one fixed shift "
                        "of the observed target (what a blind agent can learn) tolerates the noise")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    cfg = trainer.TrainConfig(env=args.env, agent="gmm", sensor=False, noise=0.0, time_aware=False)
    cfg = config.apply_overrides(cfg, dict(kv.split("=", 1) for kv in args.set))
    program = run.prepare(cfg)
    keys = jax.random.split(jax.random.key(args.seed), args.episodes)
    env, spec, skill = program.env, program.spec, program.skill

    @jax.jit
    def rate(offset, sigma):
        base_cond = skill_lib.condition(skill.gmm)
        n_decisions = math.ceil(program.cfg.episode_steps / spec.window) + 1

        def one(key):
            s = env.reset(key, target_noise=jnp.float32(0.0))
            noise = sigma * jax.random.normal(jax.random.fold_in(key, 7), (3,))
            obs_target = s.info["target_true"] + offset + noise
            s = s.replace(info={**s.info, "target_obs": obs_target}, obs={**s.obs, "target": obs_target})
            a = jnp.zeros(spec.action_dim)

            def body(carry, _):
                s, success, done = carry
                s2, info = agents.decision(env, spec, skill, base_cond, s, a)
                return (s2, success | (~done & info["success"]), done | s2.done), None

            init = (s, jnp.zeros((), bool), jnp.zeros((), bool))
            (_, success, _), _ = jax.lax.scan(body, init, None, length=n_decisions)
            return success

        return jnp.mean(jax.vmap(one)(keys).astype(jnp.float32))

    rows = []
    zero = jnp.zeros(3)

    def record(name, offset, sigma):
        r = float(rate(jnp.asarray(offset, jnp.float32), jnp.asarray(sigma, jnp.float32)))
        lo, hi = run.wilson_interval(round(r * args.episodes), args.episodes)
        rows.append({"case": name, "offset": [float(v) for v in offset], "sigma": [float(v) for v in sigma],
                     "success": r, "ci95": [lo, hi]})
        print(f"{name:24s} {100 * r:5.1f}%  [{100 * lo:.0f}, {100 * hi:.0f}]", flush=True)

    record("exact target", zero, zero)
    for axis, name in enumerate("xyz"):
        for mm in args.offsets_mm:
            record(f"{name} {mm:+.0f} mm", zero.at[axis].set(mm / 1000), zero)
    for axis, name in enumerate("xyz"):
        record(f"N(0, {args.sigma}) on {name}", zero, zero.at[axis].set(args.sigma))
    record(f"N(0, {args.sigma}) on xyz", zero, jnp.full(3, args.sigma))
    if args.with_noise:
        for axis, name in enumerate("xyz"):
            for mm in args.offsets_mm:
                record(f"{name} {mm:+.0f} mm + N(0, {args.sigma}) xyz", zero.at[axis].set(mm / 1000),
                       jnp.full(3, args.sigma))
    if args.json:
        out = {"env": args.env, "episodes": args.episodes, "seed": args.seed, "set": args.set,
               "device": jax.devices()[0].device_kind, "rows": rows}
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
