"""GMR throughput: queries/s of `predict` (vmapped), `predict_soa` and the `gmr` package.

Two settings: K=7 with 2-D in / 2-D out (a LASA position -> velocity skill, joint 4-D) and
K=3 with 3-D in / 3-D out (a 3-D position -> velocity skill, joint 6-D), float32, for
1e3 .. --max-queries (up to 1e8) queries. Each timing is the median of repeats after a warm-up (compile) call,
with `jax.block_until_ready`. `gmr` (numpy, CPU only) is timed in the same run where it is
installed, up to --gmr-max queries; on a machine without it that column is skipped.

    python bench/gmr_bench.py --max-queries 1e6 --out bench/results/gmr_bench_cpu.json
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from sacgmm_jax.skill import gmm as G
from sacgmm_jax.skill import gmr

SETTINGS = {"k7_in2_out2": (7, 2, 2), "k3_in3_out3": (3, 3, 3)}


def random_mixture(rng, k, d):
    a = rng.normal(size=(k, d, d))
    covs = a @ a.transpose(0, 2, 1) / d + 0.1 * np.eye(d)
    return rng.dirichlet(np.ones(k)), rng.normal(size=(k, d)), covs


def median_seconds(fn, min_repeats=3, budget_s=1.0):
    """Median wall time of fn() after one warm-up call; repeats until budget_s or min_repeats."""
    jax.block_until_ready(fn())
    times = []
    while len(times) < min_repeats or (sum(times) < budget_s and len(times) < 50):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-queries", type=float, default=1e7)
    parser.add_argument("--gmr-max", type=float, default=1e6, help="largest query count timed with `gmr`")
    parser.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    parser.add_argument("--out", help="write the results as JSON here")
    args = parser.parse_args()
    try:
        from gmr import GMM as GmrGMM
    except ImportError:
        GmrGMM = None
        print("gmr not installed: skipping the gmr column")

    sizes = [int(10**e) for e in range(3, 9) if 10**e <= args.max_queries]
    rng = np.random.default_rng(0)
    records = []
    for name in args.settings:
        k, d_in, d_out = SETTINGS[name]
        priors, means, covs = random_mixture(rng, k, d_in + d_out)
        in_idx = tuple(range(d_in))
        cond = gmr.condition(G.from_arrays(priors, means, covs, dtype=jnp.float32), in_idx)
        aos = jax.jit(jax.vmap(gmr.predict, in_axes=(None, 0)))
        soa = jax.jit(gmr.predict_soa)
        reference = GmrGMM(n_components=k, priors=priors, means=means, covariances=covs) if GmrGMM else None
        for q in sizes:
            x_np = rng.normal(size=(q, d_in)).astype(np.float32)
            x_aos = jax.device_put(x_np)
            x_soa = jax.device_put(np.ascontiguousarray(x_np.T))
            runs = {
                "jax_vmap_predict": lambda: aos(cond, x_aos),
                "jax_predict_soa": lambda: soa(cond, x_soa),
            }
            if reference is not None and q <= args.gmr_max:
                runs["gmr_package"] = lambda: reference.predict(np.array(in_idx), x_np)
            for method, fn in runs.items():
                s = median_seconds(fn)
                records.append({"setting": name, "method": method, "n_queries": q, "seconds": s, "queries_per_s": q / s})
                print(f"{name:12s} {method:18s} Q={q:>9d}  {s * 1e3:10.3f} ms  {q / s:10.3e} queries/s", flush=True)
            err = float(jnp.max(jnp.abs(soa(cond, x_soa).T - aos(cond, x_aos))))
            print(f"{name:12s} max |soa - vmap| = {err:.2e}", flush=True)

    if args.out:
        meta = {
            "jax": jax.__version__,
            "backend": jax.default_backend(),
            "device": str(jax.devices()[0].device_kind),
            "host": platform.processor() or platform.machine(),
            "dtype": "float32",
        }
        with open(args.out, "w") as f:
            json.dump({"meta": meta, "results": records}, f, indent=1)


if __name__ == "__main__":
    main()
