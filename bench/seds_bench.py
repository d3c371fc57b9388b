"""How long does an EM + SEDS fit take on LASA shapes?

Times (a) one shape (`fit_seds`) and (b) all 26 single-pattern shapes in one vmapped call
(`fit_seds_batch`), each first call (with compilation) and then the median of warm repeats.
Training data: demos 1-4 of each shape, subsampled. Defaults are the configuration of
bench/lasa_accuracy.py; `--fit-gating --no-learn-lyapunov --k 6` times classic SEDS.

    python bench/seds_bench.py --out bench/results/seds_bench.json
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import jax
import numpy as np

from sacgmm_jax.skill import trajectories as D
from sacgmm_jax.skill import seds


def _timed(fn, repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    warm = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        warm.append(time.perf_counter() - t0)
    return first, statistics.median(warm), out


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shape", default="Angle")
    parser.add_argument("--k", type=int, default=15)
    parser.add_argument("--objective", default="mse", choices=seds.OBJECTIVES)
    parser.add_argument("--learn-lyapunov", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--fit-gating", action=argparse.BooleanOptionalAction, default=False)
    parser.add_argument("--eps", type=float, default=0.05)
    parser.add_argument("--subsample", type=int, default=10)
    parser.add_argument("--max-iter", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=None, help="write the results as JSON here")
    args = parser.parse_args()
    kw = dict(objective=args.objective, learn_lyapunov=args.learn_lyapunov, fit_gating=args.fit_gating, eps=args.eps,
              max_iter=args.max_iter)

    train = {n: D.load_lasa(n, range(4), subsample=args.subsample) for n in D.LASA_SHAPES}
    x, v, m = train[args.shape].flat()
    first_1, warm_1, (_, info_1) = _timed(
        lambda: seds.fit_seds(jax.random.key(0), x, v, args.k, mask=m, **kw), args.repeats
    )
    print(f"one shape ({args.shape}, {int(m.sum())} points, K={args.k}, {args.objective}, "
          f"learn_lyapunov={args.learn_lyapunov}, fit_gating={args.fit_gating}): first call {first_1:.2f} s (with compilation), "
          f"warm {warm_1:.2f} s, {int(info_1.n_iter)} L-BFGS iterations")

    xs = np.stack([train[n].flat()[0] for n in D.LASA_SHAPES])
    vs = np.stack([train[n].flat()[1] for n in D.LASA_SHAPES])
    ms = np.stack([train[n].flat()[2] for n in D.LASA_SHAPES])
    keys = jax.random.split(jax.random.key(0), len(D.LASA_SHAPES))
    first_b, warm_b, (_, info_b) = _timed(
        lambda: seds.fit_seds_batch(keys, xs, vs, args.k, mask=ms, **kw), max(1, args.repeats - 2)
    )
    print(f"all {len(D.LASA_SHAPES)} shapes in one vmapped call: first call {first_b:.2f} s, warm {warm_b:.2f} s "
          f"({warm_b / len(D.LASA_SHAPES):.2f} s per shape), L-BFGS iterations max {int(np.max(info_b.n_iter))}")

    result = {
        "config": vars(args),
        "one_shape": {"first_call_s": first_1, "warm_s": warm_1, "n_iter": int(info_1.n_iter)},
        "all_shapes": {"first_call_s": first_b, "warm_s": warm_b, "n_shapes": len(D.LASA_SHAPES),
                       "n_iter_max": int(np.max(info_b.n_iter))},
        "jax": jax.__version__, "backend": jax.default_backend(), "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
    }
    if args.out:
        os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
