"""Diagnosis, not a method: SAC-GMM with the true target error in the SAC state (no sensor).

The real agent has to read the target's observation error from the sensor image; here it gets
the error itself (a deliberate leak, only in this script), so the run shows what the RL half
reaches when the information is clean. Near the oracle (`oracle_delta.py`): the encoder /
representation is the bottleneck; near the sensor run: the RL is.

    python bench/privileged_state.py --env peg --steps 4096 --out /tmp/peg_privileged
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import train  # noqa: E402
from sacgmm_jax.refine import agents  # noqa: E402
from sacgmm_jax.experiment import run  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="peg", choices=["peg", "lever", "door"])
    p.add_argument("--steps", default="4096")
    p.add_argument("--seed", default="0")
    p.add_argument("--out", required=True)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="any config key")
    args = p.parse_args()
    cfg, _ = train.parse(["--env", args.env, "--steps", args.steps, "--seed", args.seed, "--no-sensor"]
                        + [a for kv in args.set for a in ("--set", kv)])
    sensor_obs = agents.sac_obs

    def privileged_obs(env, state, with_image, *args):
        obs = sensor_obs(env, state, with_image, *args)
        error = state.info["target_true"] - state.obs["target"]
        return {**obs, "state": jnp.concatenate([obs["state"], error])}

    agents.sac_obs = privileged_obs  # trainer.build looks it up at build time
    print(run.format_summary(run.run(cfg, args.out, progress=False)))


if __name__ == "__main__":
    main()
