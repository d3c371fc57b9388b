"""Diagnosis, not a method: SAC-GMM with the true target error in the SAC state (no sensor).

The real agent has to read the target's observation error from the sensor image; here it gets
the error itself (a deliberate leak, only in this script), so the run shows what the RL half
reaches when the information is clean. Near the oracle (`oracle_delta.py`): the encoder /
representation is the bottleneck; near the sensor run: the RL is. `--error-noise` blurs the error
by a Gaussian drawn once per episode (from the episode's own key, so the same in every decision):
what a sensor that tells the error only to that precision can give at best, e.g. the residual a
supervised probe of the image leaves (`bench/tactile_probe.py`).

    python bench/privileged_state.py --env peg --steps 4096 --out /tmp/peg_privileged
    python bench/privileged_state.py --env lever --seed 0,1,2 --error-noise 0.017,0.013,0.0075 --out /tmp/lever_8mm

Several seeds run as one vmapped sweep cell (`sweep.py`'s `table.md` and `cells/` in --out).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import train  # noqa: E402
from sacgmm_jax.refine import agents  # noqa: E402
from sacgmm_jax.experiment import config as config_lib, run, sweep, sweep_spec  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="peg", choices=["peg", "lever", "door"])
    p.add_argument("--steps", default="4096")
    p.add_argument("--seed", default="0", help="a seed, or seeds as 0,1,2 (one vmapped sweep cell)")
    p.add_argument("--out", required=True)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="any config key")
    p.add_argument("--error-noise", default="0", metavar="SX[,SY,SZ]",
                   help="std (m) of the per-episode Gaussian added to the error, one for all axes or one per axis")
    args = p.parse_args()
    try:
        blur = [float(v) for v in args.error_noise.split(",")]
    except ValueError:
        p.error(f"--error-noise: {args.error_noise!r} is not one or three numbers")
    if len(blur) not in (1, 3) or min(blur) < 0:
        p.error(f"--error-noise: {args.error_noise!r} must be one or three stds >= 0")
    blur = jnp.broadcast_to(jnp.asarray(blur, jnp.float32), (3,))
    try:
        seeds = [int(v) for v in args.seed.split(",")]
    except ValueError:
        p.error(f"--seed: {args.seed!r} is not a seed or seeds as 0,1,2")
    sets = [a for kv in args.set for a in ("--set", kv)]
    cfg, _ = train.parse(["--env", args.env, "--steps", args.steps, "--seed", str(seeds[0]), "--no-sensor"] + sets)
    sensor_obs = agents.sac_obs

    def privileged_obs(env, state, with_image, *args):
        obs = sensor_obs(env, state, with_image, *args)
        error = state.info["target_true"] - state.obs["target"]
        error = error + blur * jax.random.normal(jax.random.fold_in(state.key, 0x5eed), (3,))
        return {**obs, "state": jnp.concatenate([obs["state"], error])}

    agents.sac_obs = privileged_obs  # trainer.build looks it up at build time
    if len(seeds) == 1:
        print(run.format_summary(run.run(cfg, args.out, progress=False)))
        return
    base = {k: v for k, v in config_lib.flatten_mapping(config_lib.to_dict(cfg)).items() if k != "seed"}
    spec = sweep_spec.SweepSpec.from_dict({"name": "privileged_state", "table": "table2", "base": base,
                                           "axes": {"seed": seeds}})
    sweep.run_sweep(spec, args.out, progress=False)
    print((Path(args.out) / "table.md").read_text().split("## Runs")[-1])


if __name__ == "__main__":
    main()
