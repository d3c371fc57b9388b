"""Sweep throughput: one train chunk of B runs vmapped in one program, against B = 1.

    python bench/sweep_scaling.py --env lever --runs 1 4 8 --no-sensor          # CPU-sized
    python bench/sweep_scaling.py --env peg --runs 1 10 40 --num-envs 64 --json out.json

For each B: compile + first chunk (s), then the median chunk time over >= 3 calls and >= 1 s,
and decisions/s summed over the runs. Runs differ in seed and noise (both vmapped). The skill
comes from the env's cached demos (run.prepare), as in a real sweep.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

import jax
import numpy as np
from jax.sharding import Mesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from sacgmm_jax.experiment import config as config_lib, run as run_lib, sweep  # noqa: E402
from sacgmm_jax.refine import settings as settings_lib  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="lever")
    p.add_argument("--agent", default="sacgmm")
    p.add_argument("--runs", type=int, nargs="+", default=[1, 4, 8])
    p.add_argument("--num-envs", type=int, default=2)
    p.add_argument("--window", type=int, default=32)
    p.add_argument("--updates", type=int, default=4)
    p.add_argument("--no-sensor", action="store_true")
    p.add_argument("--json")
    args = p.parse_args()
    cfg = config_lib.resolve({"env": args.env, "agent": args.agent, "num_envs": args.num_envs, "window": args.window,
                         "updates_per_iteration": args.updates, "chunk_iterations": 1, "warmup": 0,
                         "buffer_capacity": 4096, "sensor": not args.no_sensor,
                         "sac.batch_size": 64, "sac.hidden": (64, 64)})
    program = run_lib.prepare(cfg)
    mesh = Mesh(np.array(jax.devices()), ("runs",))
    rows = []
    for b in args.runs:
        batched = sweep._Batched(program, mesh)
        cfgs = [dataclasses.replace(cfg, seed=i, noise=0.01 * (i % 2)) for i in range(b)]
        settings = batched.put(settings_lib.stack([settings_lib.RunSettings.from_config(c) for c in cfgs]))
        ts, _ = batched.start(batched.put(np.arange(b, dtype=np.int32)), settings)
        t0 = time.perf_counter()
        ts, m = batched.chunk(ts, True)
        jax.block_until_ready(m)
        first = time.perf_counter() - t0
        times, t_end = [], time.perf_counter() + 1.0
        while len(times) < 3 or time.perf_counter() < t_end:
            t0 = time.perf_counter()
            ts, m = batched.chunk(ts, True)
            jax.block_until_ready(m)
            times.append(time.perf_counter() - t0)
        chunk = statistics.median(times)
        rows.append({"runs": b, "compile_first_s": first, "chunk_s": chunk,
                     "decisions_per_s": b * cfg.decisions_per_chunk / chunk})
        print(json.dumps(rows[-1]), flush=True)
    result = {"env": args.env, "agent": args.agent, "num_envs": args.num_envs, "window": args.window,
              "updates_per_iteration": args.updates, "sensor": not args.no_sensor,
              "device": f"{jax.device_count()} x {jax.devices()[0].device_kind}", "rows": rows}
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
