"""SAC gradient updates per second: batch 256, state-only vs a 64x64 image encoder, vmapped seeds.

Each timed call is one jitted `vmap(update_from_buffer)` doing `--n-updates` steps per seed
on its own buffer of random transitions (images stored uint8). Reported: updates/s of one
seed and summed over seeds. Use small counts on CPU (with `--unroll` for images); `--seeds 1 8 64` on a GPU.

    python bench/sac_updates.py --seeds 1 8 --modes state image --out bench/results/sac_updates_cpu.json
"""
from __future__ import annotations

import argparse
import functools
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from sacgmm_jax.rl import replay, sac


def obs_spec(mode, channels, size):
    spec = {"state": jax.ShapeDtypeStruct((6,), jnp.float32)}
    if mode == "image":
        spec["image"] = jax.ShapeDtypeStruct((channels, size, size), jnp.float32)
    return spec


def filled_buffer(key, spec, action_dim, capacity):
    """A full buffer of random transitions (uniform images, normal states and rewards)."""
    k = iter(jax.random.split(key, 8))

    def obs():
        o = {"state": jax.random.normal(next(k), (capacity,) + spec["state"].shape)}
        if "image" in spec:
            o["image"] = jax.random.uniform(next(k), (capacity,) + spec["image"].shape)
        return o

    items = replay.Transition(
        obs=obs(),
        action=jax.random.uniform(next(k), (capacity, action_dim), minval=-1, maxval=1),
        reward=jax.random.normal(next(k), (capacity,)),
        next_obs=obs(),
        terminated=jnp.zeros((capacity,), bool),
        truncated=jnp.zeros((capacity,), bool),
    )
    return replay.add(replay.init(capacity, replay.transition_spec(spec, action_dim)), items)


def bench_one(mode, n_seeds, args):
    config = sac.SacConfig(batch_size=args.batch, encoder_features=tuple(args.features),
                           encoder_patches=tuple(args.patches))
    spec = obs_spec(mode, args.channels, args.size)
    keys = jax.random.split(jax.random.key(0), n_seeds)
    make = jax.jit(jax.vmap(lambda k: (sac.init(k, config, spec, args.action_dim),
                                       filled_buffer(k, spec, args.action_dim, args.capacity))))
    states, buffers = make(keys)
    unroll = args.n_updates if args.unroll else 1
    step = jax.jit(jax.vmap(functools.partial(sac.update_from_buffer, n_updates=args.n_updates, unroll=unroll)))
    t = time.perf_counter()
    states, metrics = step(states, buffers, keys)
    jax.block_until_ready(states)
    compile_s = time.perf_counter() - t
    times = []
    for r in range(args.repeats):
        t = time.perf_counter()
        states, metrics = step(states, buffers, jax.random.split(jax.random.key(r + 1), n_seeds))
        jax.block_until_ready(states)
        times.append(time.perf_counter() - t)
    best = min(times)
    row = {
        "mode": mode,
        "seeds": n_seeds,
        "batch": args.batch,
        "image": list(spec["image"].shape) if "image" in spec else None,
        "encoder_features": list(args.features) if "image" in spec else None,
        "encoder_patches": list(args.patches) if "image" in spec else None,
        "n_updates_per_call": args.n_updates,
        "unrolled": bool(args.unroll),
        "first_call_s": compile_s,
        "call_s": times,
        "updates_per_s_per_seed": args.n_updates / best,
        "updates_per_s_total": n_seeds * args.n_updates / best,
        "buffer_bytes_per_seed": replay.memory_bytes(args.capacity, replay.transition_spec(spec, args.action_dim)),
        "finite": bool(all(jnp.all(jnp.isfinite(v)) for v in metrics.values())),
    }
    print(f"{mode:5s} seeds {n_seeds:3d}: {row['updates_per_s_per_seed']:9.1f} upd/s/seed "
          f"{row['updates_per_s_total']:9.1f} upd/s total (first call {compile_s:.1f}s)", flush=True)
    return row


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--modes", nargs="+", choices=["state", "image"], default=["state", "image"])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--channels", type=int, default=2)
    parser.add_argument("--action-dim", type=int, default=21)  # K=3, d=3 SAC-GMM action
    parser.add_argument("--features", type=int, nargs="+", default=list(sac.SacConfig().encoder_features),
                        help="encoder channels, one layer each")
    parser.add_argument("--patches", type=int, nargs="*", default=list(sac.SacConfig().encoder_patches),
                        help="patch size per layer; none: 4x4 stride-2 convolutions")
    parser.add_argument("--capacity", type=int, default=2048)
    parser.add_argument("--n-updates", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--unroll", action="store_true", help="unroll the update scan (XLA:CPU convs in loops are slow)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    rows = [bench_one(mode, n, args) for mode in args.modes for n in args.seeds]
    result = {
        "bench": "sac_updates",
        "device": jax.devices()[0].device_kind,
        "platform": platform.platform(),
        "jax": jax.__version__,
        "rows": rows,
    }
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1))
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
