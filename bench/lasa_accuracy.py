"""SEDS accuracy on the LASA handwriting data set, standard protocol.

26 single-pattern shapes (the Multi_Models files excluded); per shape demos 1-4 train and
5-7 test (0-based 0-3 / 4-6). Reported per shape and averaged, on the test demos at their
full rate, in the data's units (mm, mm/s):
  * test velocity RMSE   sqrt(mean_t |f(x_t) - xdot_t|^2)
  * test mean error norm mean_t |f(x_t) - xdot_t|
  * test LPV-DS RMSE     mean_t sqrt(mean_i (f(x_t) - xdot_t)_i^2): the measure of the ds-opt
                         evaluation scripts behind the published numbers (mean error norm / sqrt 2)
  * e_dot                the SEDS paper's velocity error (direction + relative speed)
  * DTW                  mean DTW distance (mm, summed over the path) between each test demo
                         and the rollout from its first point (Euler, the demo's dt, length)
  * stable               `check_stability` verdict (sym(P A_k) and 1000 sampled points)
K is fixed (--k-candidates 15, the default) or, with several candidates, chosen per shape by
a validation split of the training demos (fit on demos 1-3, validate on demo 4); the final
model is fitted on demos 1-4. Defaults: MSE objective, learned Lyapunov matrix P, gating
kept at the EM fit, eps = 0.05 1/s, training demos subsampled 10x.
As a floor for what any regressor can reach across demos, the k-nearest-neighbour
average of the training velocities (k=10) is reported too.

    python bench/lasa_accuracy.py --out bench/results/lasa_accuracy.json
"""
from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from sacgmm_jax.skill import trajectories as D
from sacgmm_jax.skill import ds, metrics as ds_metrics, seds, stability

PUBLISHED = {"SEDS-MSE": 6.34, "LPV-DS (best)": 5.19}


def _stack(demos_list):
    flat = [d.flat() for d in demos_list]
    return tuple(np.stack([f[i] for f in flat]) for i in range(3))


def _fit(demos_list, k, args, seed):
    x, v, m = _stack(demos_list)
    keys = jax.random.split(jax.random.key(seed), len(demos_list))
    models, info = seds.fit_seds_batch(
        keys, x, v, k, mask=m, objective=args.objective, learn_lyapunov=args.learn_lyapunov,
        fit_gating=args.fit_gating, eps=args.eps, max_iter=args.max_iter,
    )
    return models, info


def _errors(models, demos_list):
    """(rmse, mean error norm, e_dot, LPV-DS rmse), each (B,), of batched models on batched demos."""
    x, v, m = (jnp.asarray(a) for a in _stack(demos_list))
    pred = jax.jit(jax.vmap(lambda mdl, xs: jax.vmap(lambda z: seds.velocity(mdl, z))(xs)))(models, x.astype(
        models.a.dtype))
    rmse = jax.vmap(ds_metrics.velocity_rmse)(pred, v, m)
    norm = jnp.sum(jnp.where(m, jnp.linalg.norm(pred - v, axis=-1), 0.0), axis=-1) / jnp.sum(m, axis=-1)
    e_dot = jax.vmap(ds_metrics.seds_velocity_error)(pred, v, m)
    lpv = jax.vmap(ds_metrics.lpvds_rmse)(pred, v, m)
    return np.asarray(rmse), np.asarray(norm), np.asarray(e_dot), np.asarray(lpv)


def _knn_rmse(train, test, k=10):
    x, v, m = train.flat()
    xt, vt, mt = test.flat()
    x, v, xt, vt = x[m], v[m], xt[mt], vt[mt]
    d2 = np.sum((xt[:, None] - x[None]) ** 2, axis=-1)
    idx = np.argpartition(d2, k, axis=1)[:, :k]
    pred = v[idx].mean(axis=1)
    return float(np.sqrt(np.mean(np.sum((pred - vt) ** 2, axis=-1))))


def _dtw(model, test, dt_subsample):
    """Mean DTW distance (mm) between the test demos and rollouts from their first points."""
    sub = test.x[:, ::dt_subsample]
    mask = test.mask[:, ::dt_subsample]
    dt = float(test.times[0, dt_subsample])
    starts = jnp.asarray(test.x[:, 0], model.a.dtype)
    roll = jax.vmap(lambda x0: ds.rollout(lambda x: seds.velocity(model, x), x0, dt=dt, n_steps=sub.shape[1] - 1))
    traj = roll(starts)
    dist = jax.vmap(ds_metrics.dtw_distance)(traj, jnp.asarray(sub, traj.dtype), jnp.asarray(mask), jnp.asarray(mask))
    return float(jnp.mean(dist))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--k-candidates", type=int, nargs="+", default=[15],
                        help="several: choose per shape by validation; one: use it for every shape")
    parser.add_argument("--objective", default="mse", choices=seds.OBJECTIVES)
    parser.add_argument("--learn-lyapunov", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--fit-gating", action=argparse.BooleanOptionalAction, default=False)
    parser.add_argument("--eps", type=float, default=0.05, help="contraction margin (1/s)")
    parser.add_argument("--subsample", type=int, default=10)
    parser.add_argument("--max-iter", type=int, default=1000)
    parser.add_argument("--dtw-subsample", type=int, default=5, help="DTW on every n-th sample")
    parser.add_argument("--shapes", nargs="+", default=list(D.LASA_SHAPES))
    parser.add_argument("--out", default=None, help="write the results as JSON here")
    args = parser.parse_args()
    t_start = time.perf_counter()

    train = [D.load_lasa(n, range(4), subsample=args.subsample) for n in args.shapes]
    inner = [D.load_lasa(n, range(3), subsample=args.subsample) for n in args.shapes]
    val = [D.load_lasa(n, [3]) for n in args.shapes]
    test = [D.load_lasa(n, range(4, 7)) for n in args.shapes]

    val_rmse, fits = {}, {}
    for k in args.k_candidates:
        if len(args.k_candidates) > 1:  # a single candidate needs no validation fit
            models_inner, _ = _fit(inner, k, args, seed=1)
            val_rmse[k] = _errors(models_inner, val)[0]
            print(f"K={k}: mean validation RMSE {val_rmse[k].mean():.2f} mm/s", flush=True)
        fits[k] = _fit(train, k, args, seed=0)
        print(f"K={k} fitted ({time.perf_counter() - t_start:.0f} s so far)", flush=True)
    ks = np.array(args.k_candidates)
    best_k = ks[np.argmin(np.stack([val_rmse[k] for k in ks]), axis=0)] if len(ks) > 1 else np.full(len(train), ks[0])

    rows = []
    for i, name in enumerate(args.shapes):
        k = int(best_k[i])
        models, info = fits[k]
        model = jax.tree.map(lambda a: a[i], models)
        rmse, norm, e_dot, lpv = (float(a[0]) for a in _errors(jax.tree.map(lambda a: a[None], model), [test[i]]))
        train_err = _errors(jax.tree.map(lambda a: a[None], model), [train[i]])
        train_rmse, train_lpv = float(train_err[0][0]), float(train_err[3][0])
        report = stability.check_stability(model, key=jax.random.key(i))
        rows.append({
            "shape": name, "k": k, "test_rmse": rmse, "test_mean_error_norm": norm, "train_rmse": train_rmse,
            "test_lpvds_rmse": lpv, "train_lpvds_rmse": train_lpv,
            "e_dot": e_dot, "dtw_mm": _dtw(model, test[i], args.dtw_subsample), "stable": report.stable,
            "max_sym_eig": float(report.max_sym_eig.max()), "lbfgs_iters": int(info.n_iter[i]),
            "knn_test_rmse": _knn_rmse(train[i], test[i]),
        })
        r = rows[-1]
        print(f"{name:17s} K={k:2d} test RMSE {rmse:6.2f}  |err| {norm:6.2f}  train RMSE {train_rmse:6.2f}  "
              f"e_dot {e_dot:.3f}  DTW {r['dtw_mm']:7.0f}  kNN {r['knn_test_rmse']:6.2f}  "
              f"{'stable' if report.stable else 'NOT STABLE'} (max eig {r['max_sym_eig']:.3f})", flush=True)

    mean = {key: float(np.mean([r[key] for r in rows])) for key in
            ("test_rmse", "test_mean_error_norm", "train_rmse", "test_lpvds_rmse", "train_lpvds_rmse", "e_dot",
             "dtw_mm", "knn_test_rmse")}
    all_stable = all(r["stable"] for r in rows)
    print(f"mean over {len(rows)} shapes: test RMSE {mean['test_rmse']:.2f} mm/s, mean |err| "
          f"{mean['test_mean_error_norm']:.2f} mm/s, train RMSE {mean['train_rmse']:.2f}, e_dot {mean['e_dot']:.3f}, "
          f"DTW {mean['dtw_mm']:.0f} mm; LPV-DS measure: test {mean['test_lpvds_rmse']:.2f}, train "
          f"{mean['train_lpvds_rmse']:.2f} mm/s; kNN floor {mean['knn_test_rmse']:.2f}; all stable: {all_stable}")
    print(f"published (their protocol): {PUBLISHED}; total {time.perf_counter() - t_start:.0f} s")
    if args.out:
        os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
        with open(args.out, "w") as f:
            json.dump({"config": vars(args), "mean": mean, "all_stable": all_stable, "per_shape": rows,
                       "published": PUBLISHED, "jax": jax.__version__, "backend": jax.default_backend(),
                       "seconds": time.perf_counter() - t_start}, f, indent=2)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
