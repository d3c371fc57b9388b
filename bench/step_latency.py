"""Small-batch step latency and run-to-run reproducibility of an env under the current XLA_FLAGS.

    XLA_FLAGS=--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUDNN,CUSTOM_CALL,WHILE,CONDITIONAL \
        python bench/step_latency.py --env peg --batch 64,640 --json out.json

On a GPU a physics step of a 64-env batch costs ~0.75 ms (peg, H100, 2026-12-16: 6.0 ms per
control step of 8 substeps), and an evaluation or training chunk is a chain of such steps: that latency, not throughput, sets
a sweep cell's wall time. MJX's constraint solver and line search are data-dependent while loops,
and XLA:GPU brings each loop's predicate back to the host every iteration; the flags under test
are the ones that move such loops onto the device (command buffers / CUDA graphs with WHILE and
CONDITIONAL) or make reductions deterministic. For each batch: ms per physics step of the whole batch (env_bench's
timed 32-step window) and whether two identical 10-window rollouts from the same states agree
bitwise (max |qpos difference|). Runs on the CPU too (where the flags are inert).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
import envs  # noqa: E402
from env_bench import WINDOW, bench_mjx  # noqa: E402

REPEAT_WINDOWS = 10


def repeat_diff(env, batch: int) -> float:
    """max |qpos_a - qpos_b| after REPEAT_WINDOWS windows of two identical rollouts."""
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(1), batch))

    def rollout(s):
        def body(s, _):
            return env.step(s, env.expert_action(s, s.obs["target"])), None
        return jax.lax.scan(body, s, None, length=WINDOW * REPEAT_WINDOWS)[0]

    run = jax.jit(jax.vmap(rollout))
    a = run(states).data.qpos
    b = run(states).data.qpos
    return float(jnp.max(jnp.abs(a - b)))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="peg", help=f"one of {envs.names()}")
    p.add_argument("--batch", default="64", help="comma-separated batch sizes")
    p.add_argument("--json", required=True)
    args = p.parse_args()
    env = envs.make(args.env)
    out = {"env": args.env, "device": str(jax.devices()[0]), "device_kind": jax.devices()[0].device_kind,
           "jax": jax.__version__, "xla_flags": os.environ.get("XLA_FLAGS", ""), "rows": []}
    for b in (int(x) for x in args.batch.split(",")):
        row = bench_mjx(env, b)
        row["ms_per_batch_env_step"] = round(b / row["env_steps_per_s"] * 1e3, 4)
        row["ms_per_batch_physics_step"] = round(b / row["physics_steps_per_s"] * 1e3, 4)
        row["repeat_max_qpos_diff"] = repeat_diff(env, b)
        out["rows"].append(row)
        print(json.dumps(row), flush=True)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
