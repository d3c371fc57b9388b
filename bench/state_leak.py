"""Does the SAC state tell the target's observation error later in the episode? A probe per decision.

At reset the sensor-free SAC state (the pose relative to the observed target, the time left)
holds nothing about the error (tests/test_noise_leak.py). Later it may: where the robot touches
the task (the lever's handle, the peg's board) the contact moves it off the path the skill would
take in free space, and that path, in the relative frame, is a function of the start alone. Here
the base GMM runs N episodes at the task's noise; at each decision the held-out R^2 of the error
(observed - true target) from the state of the episodes still running: the reset test's cubic
ridge, fitted on 60% of them, on the state clipped to the fit rows' 0.5-99.5 percentiles (no
cubic extrapolation). R^2 near 0 at every decision: the base skill's own contacts tell nothing
(an agent could still probe); well above 0: proprioception alone tells that much of the error,
and a sensor-free agent can learn to correct it in the episode's later decisions.

    python bench/state_leak.py --env lever --episodes 1500 --json bench/results/state_leak_lever_cpu.json
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
from test_noise_leak import heldout_r2  # noqa: E402  (the reset test's regression, not a copy of it)
from sacgmm_jax.refine import agents, trainer  # noqa: E402
from sacgmm_jax.experiment import run  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="lever", choices=["peg", "lever", "door"])
    p.add_argument("--episodes", type=int, default=1500)
    p.add_argument("--noise", type=float, default=0.01)
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    if args.episodes < 50:
        raise SystemExit(f"--episodes must be >= 50 for a held-out fit, got {args.episodes}")
    t0 = time.perf_counter()
    cfg = trainer.TrainConfig(env=args.env, agent="gmm", sensor=False, noise=args.noise, time_aware=True)
    program = run.prepare(cfg)
    su = trainer.make_setup(program.cfg, program.env, program.skill)   # what the trainer reads
    env, spec = su.env, su.spec
    n_decisions = math.ceil(su.cfg.episode_steps / spec.window)
    keys = run.episode_keys(jax.random.key(args.seed), 0, args.episodes)

    @jax.jit
    def rollout(keys):
        def one(key):
            s = env.reset(key)
            a = jnp.zeros(spec.action_dim)

            def body(s, _):
                obs = trainer.observe(su, s)["state"]   # the SAC state, as in training
                live = ~s.done
                s2, info = agents.decision(env, spec, su.skill, su.base_cond, s, a)
                return s2, (obs, live, info["success"])

            _, (obs, live, success) = jax.lax.scan(body, s, None, length=n_decisions)
            return obs, live, success, s.obs["target"] - s.info["target_true"]

        return jax.vmap(one)(keys)

    obs, live, success, error = (np.asarray(x, np.float64) for x in rollout(keys))
    live = live.astype(bool)
    print(f"{args.env}: {args.episodes} episodes, {n_decisions} decisions, base GMM success "
          f"{100 * success.any(1).mean():.1f}%, {time.perf_counter() - t0:.0f} s", flush=True)
    rows = []
    for k in range(n_decisions):
        idx = np.flatnonzero(live[:, k])
        n_fit = int(0.6 * len(idx))
        row = {"decision": k, "live": int(len(idx))}
        if len(idx) >= 50:
            x = obs[idx, k]
            lo, hi = np.percentile(x[:n_fit], [0.5, 99.5], axis=0)
            r2 = heldout_r2(np.clip(x, lo, hi), error[idx], n_fit=n_fit)   # no cubic extrapolation
            row["r2"] = [float(v) for v in r2]
        rows.append(row)
        r2s = " ".join(f"{v:+.2f}" for v in row.get("r2", [])) or "-"
        print(f"decision {k:2d}: live {row['live']:5d}  R^2 x y z {r2s}", flush=True)
    if args.json:
        out = {"env": args.env, "episodes": args.episodes, "noise": args.noise, "seed": args.seed,
               "device": jax.devices()[0].device_kind, "base_gmm_success": float(success.any(1).mean()),
               "wall_s": time.perf_counter() - t0, "rows": rows}
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
