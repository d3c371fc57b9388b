"""How much a target error costs on the peg task: the scripted expert aimed at the true hole plus
N(0, sigma) per axis, in C MuJoCo (`PegEnv.c_episode`), from the env's own random resets.

    python bench/peg_calibration.py                      # sigma 0, 5 mm, 1 cm, 2 cm; 100 episodes
    python bench/peg_calibration.py --sigma 0.01 --episodes 200 --rim_radius 0.004

This is the calibration behind the defaults (3 mm clearance a side, 3 mm rim beads, 2 cm success
depth): with sigma = 1 cm the open-loop expert should succeed ~20 % of the time (the rate the
issue expects from a demo-fitted GMM without SAC), with sigma = 0 always. Measured on 100
episodes (2-core CPU, 2026-12-18, the scene of that date), sigma 0 / 5 mm / 1 cm / 2 cm: 100 / 68
/ 24 / 5 % with 3 mm beads, 100 / 91 / 38 / 9 % with 6 mm (95 % intervals are about +-9 %); the
same 100 / 68 / 24 / 5 % on the board sloped 0.15 rad toward the hole (2026-12-25, the default since).
"""
from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import envs  # noqa: E402
from envs import expert  # noqa: E402
from envs.base import take  # noqa: E402


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate k / n."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sigma", default="0,0.005,0.01,0.02", help="comma-separated target-error stds (m)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--clearance", type=float, default=None)
    parser.add_argument("--rim_radius", type=float, default=None)
    parser.add_argument("--board_slope", type=float, default=None)
    parser.add_argument("--json", default=None, help="write results here")
    args = parser.parse_args()

    overrides = {k: getattr(args, k) for k in ("clearance", "rim_radius", "board_slope") if getattr(args, k) is not None}
    env = envs.make("peg", **overrides)
    cfg = env.config
    move = jax.jit(functools.partial(
        expert.align_then_descend, hover=cfg.expert_hover, depth=cfg.expert_depth,
        align_tol=cfg.expert_align_tol, gain=cfg.expert_gain, max_speed=cfg.max_speed,
    ))
    starts = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(args.seed), args.episodes))
    rng = np.random.default_rng(args.seed)
    geometry = {"clearance": cfg.clearance, "rim_radius": cfg.rim_radius, "board_slope": cfg.board_slope,
                "success_depth": cfg.success_depth}
    result = {"config": geometry, "runs": []}
    for sigma in (float(s) for s in args.sigma.split(",")):
        wins, lengths = 0, []
        for i in range(args.episodes):
            one = take(starts, i)
            target = np.asarray(one.info["target_true"])
            aim = jnp.asarray(target + sigma * rng.normal(size=3), jnp.float32)
            success, steps = env.c_episode(
                mjx.get_data(env.mj_model, one.data), target, lambda p: move(jnp.asarray(p, jnp.float32), aim)
            )
            if success:
                wins += 1
                lengths.append(steps)
        lo, hi = wilson(wins, args.episodes)
        row = {"sigma": sigma, "episodes": args.episodes, "success_rate": wins / args.episodes,
               "ci95": [round(lo, 3), round(hi, 3)], "mean_steps_success": float(np.mean(lengths)) if lengths else None}
        result["runs"].append(row)
        print(json.dumps(row))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
