"""Cost of the lever/door sensors and steps: 64x64 ray-cast depth / RGB frames and env steps.

`python bench/camera_bench.py [--batch 64] [--reps 20] [--json PATH]` prints one line per item
and writes a JSON record (default bench/results/camera_bench_<platform>.json). Timings are the
median over `reps` calls of an already compiled `jit(vmap(...))`, after `block_until_ready`.
"""
from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs


def timed(fn, *args, reps: int) -> tuple[float, float]:
    """(compile + first call seconds, median seconds per later call)."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return first, float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--reps", type=int, default=20)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    device = jax.devices()[0]
    record = {"device": f"{device.platform}:{device.device_kind}", "jax": jax.__version__,
              "batch": args.batch, "python": platform.python_version(), "items": {}}
    keys = jax.random.split(jax.random.key(0), args.batch)
    for name in ("lever", "door"):
        env = envs.make(name)
        state = jax.jit(jax.vmap(env.reset))(keys)
        items = {
            "image": (jax.jit(jax.vmap(env.sensor_image)), (state,)),
            "step": (jax.jit(jax.vmap(env.step)), (state, jnp.zeros((args.batch, 3)))),
        }
        for item, (fn, fn_args) in items.items():
            first, per_call = timed(fn, *fn_args, reps=args.reps)
            res = {"compile_s": round(first, 3), "ms_per_call": round(1e3 * per_call, 4)}
            if item == "step":
                res["env_steps_per_s"] = round(args.batch / per_call)
                res["physics_steps_per_s"] = round(args.batch * env.config.n_substeps / per_call)
            record["items"][f"{name}_{item}"] = res
            print(f"{record['device']} B={args.batch} {name} {item}: {res}", flush=True)
    path = Path(args.json or Path(__file__).parent / "results" / f"camera_bench_{device.platform}.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2))
    print("wrote", path)


if __name__ == "__main__":
    main()
