"""Fit SEDS to a LASA handwriting shape, check its stability and draw the learned field.

SEDS (Khansari-Zadeh & Billard 2011) learns a velocity field xdot = f(x) from a few
demonstrations that is globally asymptotically stable at the target (the origin) by
construction. This example

  1. loads demos 0..train-1 of a LASA shape (`trajectories.load_lasa`; target at the origin,
     mm and mm/s) and fits SEDS to them (`seds.fit_seds`),
  2. runs the library's stability check (`stability.check_stability`) on the fit,
  3. measures how well the field reproduces all 7 demos, the fitted ones and the held-out
     rest: velocity RMSE of f(x) against the demo's velocities at the demo's points, and the
     DTW distance between the demo and a rollout from its first point (`ds.rollout`,
     vmapped over starts) for the demo's duration, per sample,
  4. writes a PNG of the field's streamlines with the demos and the rollouts drawn over it.

Run (about 20 s on a 2-core CPU, most of it compilation):

    python examples/seds_lasa.py                         # Angle -> seds_Angle.png
    python examples/seds_lasa.py --shape Sshape --components 7 --out /tmp/sshape.png

From Python, `main(["--shape", "CShape"])` runs it and returns the figures as a dict.
"""
from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import matplotlib
import numpy as np

matplotlib.use("Agg")  # files only: no display needed
import matplotlib.pyplot as plt  # noqa: E402

from sacgmm_jax.skill import ds, metrics, seds, stability, trajectories  # noqa: E402

N_LASA_DEMOS = 7  # every LASA shape has 7 demonstrations


def fit(key, demos: trajectories.Demos, args: argparse.Namespace):
    """SEDS on all samples of `demos` -> (SedsModel, SedsInfo)."""
    x, xdot, mask = demos.flat()  # (M*T, d) each; mask (M*T,) marks real samples, not padding
    return seds.fit_seds(key, x, xdot, args.components, mask=mask, eps=args.eps, objective=args.objective,
                         learn_lyapunov=args.lyapunov, fit_gating=args.fit_gating)


def reproduce(model: seds.SedsModel, demos: trajectories.Demos, settle: float) -> dict:
    """Per-demo errors of the field against `demos` (M demos of T samples, padded).

    Returns velocity RMSE (M,) in mm/s, DTW per sample (M,) in mm, the rollouts (M, T, d),
    their end points' distance to the target (M,) in mm, and that distance after `settle`
    times the demo's duration (M,).
    """
    x, xdot, mask = (jnp.asarray(a) for a in (demos.x, demos.xdot, demos.mask))
    x, xdot = x.astype(jnp.float32), xdot.astype(jnp.float32)
    field = jax.vmap(jax.vmap(lambda p: seds.velocity(model, p)))  # (M, T, d) -> (M, T, d)
    rmse = jax.vmap(metrics.velocity_rmse)(field(x), xdot, mask)
    n_samples = demos.x.shape[1]
    dt = float(np.median(np.diff(demos.times[0, : int(demos.lengths[0])])))

    # One rollout per demo start, vmapped over the starts; n_steps is static (the scan's length).
    def run(n_steps):
        return jax.jit(jax.vmap(lambda x0: ds.rollout(lambda p: seds.velocity(model, p), x0, dt=dt,
                                                      n_steps=n_steps)))(x[:, 0])

    paths = run(n_samples - 1)  # as long as the (padded) demo
    dtw = jax.jit(jax.vmap(metrics.dtw_distance))(paths, x, mask, mask)
    end = jnp.linalg.norm(paths[jnp.arange(len(paths)), demos.lengths - 1], axis=-1)
    # Stability in practice: every rollout keeps going to the target.
    settled = jnp.linalg.norm(run(int(settle * (n_samples - 1)))[:, -1], axis=-1)
    return dict(velocity_rmse=np.asarray(rmse), dtw_per_sample=np.asarray(dtw) / demos.lengths,
                paths=np.asarray(paths), end_dist=np.asarray(end), settled_dist=np.asarray(settled))


def plot(model, demos: trajectories.Demos, paths: np.ndarray, n_train: int, title: str, out: str,
         grid: int) -> None:
    """Streamlines of f on a grid x grid box around the demos, demos and rollouts over them."""
    pts = demos.x[demos.mask]
    lo, hi = pts.min(0), pts.max(0)
    lo, hi = lo - 0.15 * (hi - lo), hi + 0.15 * (hi - lo)
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], grid), np.linspace(lo[1], hi[1], grid))
    q = jnp.asarray(np.stack([gx.ravel(), gy.ravel()], -1), jnp.float32)  # (grid^2, 2)
    v = np.asarray(jax.jit(jax.vmap(lambda p: seds.velocity(model, p)))(q)).reshape(grid, grid, 2)
    speed = np.linalg.norm(v, axis=-1)

    fig, ax = plt.subplots(figsize=(7, 6))
    stream = ax.streamplot(gx, gy, v[..., 0], v[..., 1], color=speed, cmap="viridis", density=1.4, linewidth=0.8)
    fig.colorbar(stream.lines, ax=ax, shrink=0.8, label="|f(x)| (mm/s)")
    for i in range(demos.n_demos):
        n = int(demos.lengths[i])
        label = {0: "fitted demos", n_train: "held-out demos"}.get(i)  # one legend entry per kind
        ax.plot(*demos.x[i, :n].T, color="k" if i < n_train else "tab:orange", lw=1.5, label=label)
        ax.plot(*paths[i, :n].T, "--", color="tab:red", lw=1.2, label="rollouts" if i == 0 else None)
    ax.plot(*demos.x[:, 0].T, "o", color="tab:red", ms=4)
    ax.plot(0.0, 0.0, "*", color="tab:green", ms=14, label="target")
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), aspect="equal", xlabel="x (mm)", ylabel="y (mm)", title=title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--shape", default="Angle", help="a 2-D LASA shape (trajectories.LASA_SHAPES)")
    p.add_argument("--train", type=int, default=4, help="fit demos 0..train-1; the rest are held out")
    p.add_argument("--components", type=int, default=5)
    p.add_argument("--eps", type=float, default=0.1, help="contraction margin (1/s)")
    p.add_argument("--objective", default="mse", choices=seds.OBJECTIVES)
    # Defaults: a learned Lyapunov function V = x'Px and the EM gating kept, which follow LASA
    # shapes that first move away from the target and generalise better between demos
    # (sacgmm_jax/skill/seds.py); --no-lyapunov --fit-gating is classic SEDS.
    p.add_argument("--lyapunov", action=argparse.BooleanOptionalAction, default=True,
                   help="learn P of V = x'Px (else P = I)")
    p.add_argument("--fit-gating", action=argparse.BooleanOptionalAction, default=False,
                   help="also optimise priors, means and covariances")
    p.add_argument("--subsample", type=int, default=20, help="keep every n-th demo sample for the fit")
    p.add_argument("--eval-subsample", type=int, default=5, help="the same for the evaluation")
    p.add_argument("--settle", type=float, default=10.0,
                   help="rollout length of the convergence check, in demo durations")
    p.add_argument("--grid", type=int, default=60, help="streamline grid points per axis")
    p.add_argument("--out", default=None, help="PNG path (default seds_<shape>.png)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if not 1 <= args.train <= N_LASA_DEMOS:
        p.error(f"--train must be in [1, {N_LASA_DEMOS}], got {args.train}")
    args.out = args.out or f"seds_{args.shape}.png"
    return args


def main(argv=None) -> dict:
    args = parse(argv)
    t0 = time.perf_counter()
    key_fit, key_check = jax.random.split(jax.random.key(args.seed))
    train = trajectories.load_lasa(args.shape, range(args.train), subsample=args.subsample)
    model, info = fit(key_fit, train, args)
    t_fit = time.perf_counter() - t0
    # Sampled in a box around the fitted components, plus every demo point.
    report = stability.check_stability(model, key=key_check)
    report_demos = stability.check_stability(model, samples=train.x[train.mask])

    every = trajectories.load_lasa(args.shape, range(N_LASA_DEMOS), subsample=args.eval_subsample)
    rep = reproduce(model, every, args.settle)
    fitted, held_out = slice(0, args.train), slice(args.train, None)
    verdict = "stable" if report.stable and report_demos.stable else "NOT shown stable"
    plot(model, every, rep["paths"], args.train,
         f"SEDS on LASA {args.shape}: K={args.components}, {verdict}", args.out, args.grid)
    seconds = time.perf_counter() - t0

    def mean(a, part):
        return float(np.mean(a[part])) if a[part].size else float("nan")

    figures = dict(
        shape=args.shape, stable=report.stable and report_demos.stable, report=str(report),
        max_sym_eig=float(report.max_sym_eig.max()), loss=float(info.loss), init_loss=float(info.init_loss),
        n_iter=int(info.n_iter),
        rmse_fitted=mean(rep["velocity_rmse"], fitted), rmse_held_out=mean(rep["velocity_rmse"], held_out),
        dtw_fitted=mean(rep["dtw_per_sample"], fitted), dtw_held_out=mean(rep["dtw_per_sample"], held_out),
        end_dist=rep["end_dist"], settled_dist=rep["settled_dist"],
        rms_speed=float(np.sqrt(np.mean(np.sum(every.xdot[every.mask] ** 2, axis=-1)))),
        out=args.out, fit_seconds=t_fit, seconds=seconds,
    )
    kind = ("learned P" if args.lyapunov else "P = I") + (", gating fitted" if args.fit_gating else ", EM gating")
    print(f"{args.shape}: SEDS K={args.components}, {args.objective}, {kind}, fitted to demos 0-{args.train - 1} "
          f"({int(train.lengths.sum())} samples), loss {figures['init_loss']:.3g} -> {figures['loss']:.3g} "
          f"in {figures['n_iter']} L-BFGS steps, {t_fit:.1f} s")
    print(f"  stability (box samples): {report}")
    print(f"  stability (demo points): {report_demos}")
    print(f"  velocity RMSE   fitted {figures['rmse_fitted']:.2f}  held-out {figures['rmse_held_out']:.2f} mm/s "
          f"(rms demo speed {figures['rms_speed']:.1f})")
    print(f"  DTW per sample  fitted {figures['dtw_fitted']:.2f}  held-out {figures['dtw_held_out']:.2f} mm; "
          f"rollouts end at most {figures['end_dist'].max():.2f} mm from the target "
          f"({figures['settled_dist'].max():.3f} mm after {args.settle:g}x as long)")
    print(f"  wrote {args.out}; {seconds:.1f} s")
    return figures


if __name__ == "__main__":
    main()
