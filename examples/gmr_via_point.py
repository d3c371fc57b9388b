"""Bend a learned skill through a via-point: GMR under `jit`, `vmap` and `grad`.

A skill is a Gaussian mixture over (x, xdot); Gaussian mixture regression (GMR) of xdot on x
gives the velocity field xdot = f(x) that a robot follows from wherever it starts. This
example

  1. fits SEDS to a few demonstrations of a LASA handwriting shape and takes its joint GMM,
  2. rolls the field out with `lax.scan` (`ds.rollout`) from every demo's start (`vmap`),
  3. picks a via-point beside the reproduced path, takes `grad` of a rollout loss with
     respect to every component's mean, runs Adam on each component's mean (one `lax.scan`
     per component, `vmap` over components, `jit`) and keeps the component that ends lowest,
     so that every path passes through the via-point and still ends at the target,
  4. prints how far the paths pass from the via-point before and after, and what the
     library's stability check says about the adapted mixture.

Moving a component's joint mean (mu_x, mu_xdot) is the kind of change the SAC-GMM agent
makes with its action; here a gradient chooses it instead of a policy. It gives component k
an offset b_k = mu_xdot,k - A_k mu_x,k, so the SEDS stability proof no longer covers the
adapted mixture (the check reports the offset; the end-point term keeps the paths at the
target). Moving only the SEDS position mean (`model.replace(means=...)`, then `seds.to_gmm`
inside the loss) keeps the proof for every delta, but it moves where A_k acts, not what A_k
does, and bends these paths far less.

Run (15-25 s on a 2-core CPU, half of it compiling the SEDS fit):

    python examples/gmr_via_point.py
    python examples/gmr_via_point.py --shape Sshape --offset 5 --iters 400

From Python, `main(["--iters", "50"])` runs it and returns the figures as a dict.
"""
from __future__ import annotations

import argparse
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from sacgmm_jax.skill import ds, gmm, gmr, seds, stability, trajectories


def fit_skill(key, shape: str, n_demos: int, n_components: int, subsample: int):
    """SEDS fitted to LASA demos 0..n_demos-1 of `shape` -> (SedsModel, Demos).

    `seds.to_gmm(model)` is the same skill as a joint Gmm over (x, xdot), which GMR reads out.
    """
    demos = trajectories.load_lasa(shape, range(n_demos), subsample=subsample)
    x, xdot, mask = demos.flat()  # (M*T, d) each; mask (M*T,) marks real samples, not padding
    model, _ = seds.fit_seds(key, x, xdot, n_components, mask=mask, eps=0.1)
    return model, demos


def move_mean(joint: gmm.Gmm, k, delta: jax.Array) -> gmm.Gmm:
    """The joint Gmm over (x, xdot) (2d dims) with component k's mean moved by delta (2d,).

    k may be traced (it is vmapped over below); a pure function, so `grad` flows into delta.
    """
    return joint.replace(means=joint.means.at[k].add(delta))


def rollout(joint, x0: jax.Array, dt: float, n_steps: int) -> jax.Array:
    """Euler rollout of GMR xdot | x from x0 (d,) -> path (n_steps + 1, d)."""
    d = x0.shape[-1]
    # `condition` once per mixture, outside the scan; each step's `predict` is a few mat-vecs.
    cond = gmr.condition(joint, in_idx=tuple(range(d)), out_idx=tuple(range(d, 2 * d)))
    return ds.rollout(lambda x: gmr.predict(cond, x), x0, dt=dt, n_steps=n_steps)


def path_costs(joint, x0, via, dt: float, n_steps: int):
    """For one start x0 (d,): (squared distance from via (d,) to the path's closest point,
    squared distance of the path's end to the target at 0), both ()."""
    path = rollout(joint, x0, dt, n_steps)
    # Squared distances, so the gradient stays finite when the path hits via exactly.
    return jnp.min(jnp.sum((path - via) ** 2, axis=-1)), jnp.sum(path[-1] ** 2)


# The batched version: one joint GMM, starts (S, d) -> ((S,), (S,)).
batched_costs = jax.vmap(path_costs, in_axes=(None, 0, None, None, None))


def loss(delta, joint, k, starts, via, *, dt, n_steps, end_weight):
    """Mean over starts (S, d) of the via-point cost plus end_weight x the end-point cost.

    delta (2d,) moves component k's mean (see `move_mean`). Differentiable in delta and joint.
    """
    via_sq, end_sq = batched_costs(move_mean(joint, k, delta), starts, via, dt, n_steps)
    return jnp.mean(via_sq + end_weight * end_sq)


def beside(path: np.ndarray, offset: float, at: float = 0.5) -> np.ndarray:
    """A point `offset` to the left of a 2-D path (T, 2), a fraction `at` along its length."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=-1)
    arc = np.r_[0.0, np.cumsum(seg)]
    i = min(int(np.searchsorted(arc, at * arc[-1])), len(seg) - 1)
    tangent = (path[i + 1] - path[i]) / seg[i]
    return path[i] + offset * np.array([-tangent[1], tangent[0]])


def parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--shape", default="Angle", help="a 2-D LASA shape (trajectories.LASA_SHAPES)")
    p.add_argument("--demos", type=int, default=4, help="demos to fit; their first points are the starts")
    p.add_argument("--components", type=int, default=5)
    p.add_argument("--subsample", type=int, default=20, help="keep every n-th demo sample for the fit")
    p.add_argument("--offset", type=float, default=8.0, help="via-point distance from the path (mm)")
    p.add_argument("--dt", type=float, default=0.02, help="Euler step (s)")
    p.add_argument("--horizon", type=float, default=1.5, help="rollout duration / longest demo's")
    p.add_argument("--iters", type=int, default=200, help="Adam steps")
    p.add_argument("--lr", type=float, default=1.0, help="Adam step size (mm, mm/s)")
    p.add_argument("--end-weight", type=float, default=1.0, help="weight of the end-at-target cost")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def main(argv=None) -> dict:
    args = parse(argv)
    t0 = time.perf_counter()
    key_fit, key_check = jax.random.split(jax.random.key(args.seed))
    model, demos = fit_skill(key_fit, args.shape, args.demos, args.components, args.subsample)
    joint = seds.to_gmm(model)  # K components over R^2d
    d, n_comp = model.dim, model.n_components
    starts = jnp.asarray(demos.x[:, 0], jnp.float32)  # (S, d): each demo's first point
    n_steps = int(np.ceil(args.horizon * demos.times.max() / args.dt))  # static: the scan's length
    objective = functools.partial(loss, dt=args.dt, n_steps=n_steps, end_weight=args.end_weight)
    zero = jnp.zeros(2 * d, jnp.float32)

    path0 = np.asarray(jax.jit(rollout, static_argnums=(2, 3))(joint, starts[0], args.dt, n_steps))
    via = jnp.asarray(beside(path0, args.offset), jnp.float32)  # (d,)

    # How sensitive the loss is to each component's mean: vmap over k of grad at delta = 0 -> (K, 2d).
    grads = jax.jit(jax.vmap(lambda k: jax.grad(objective)(zero, joint, k, starts, via)))(jnp.arange(n_comp))
    grad_norms = jnp.linalg.norm(grads, axis=-1)

    costs = jax.jit(batched_costs, static_argnums=(3, 4))
    via_sq, end_sq = costs(joint, starts, via, args.dt, n_steps)
    # vmap only batches: one start at a time through the unbatched function gives the same.
    single = jax.jit(path_costs, static_argnums=(3, 4))
    via_sq_loop = np.array([float(single(joint, s, via, args.dt, n_steps)[0]) for s in starts])

    opt = optax.adam(optax.cosine_decay_schedule(args.lr, args.iters))

    def optimise(k):
        """Adam on component k's mean delta, one `lax.scan` -> (delta (2d,), final loss ())."""
        def update(carry, _):
            delta, opt_state = carry
            g = jax.grad(objective)(delta, joint, k, starts, via)
            updates, opt_state = opt.update(g, opt_state)
            return (optax.apply_updates(delta, updates), opt_state), None

        (delta, _), _ = jax.lax.scan(update, (zero, opt.init(zero)), None, length=args.iters)
        return delta, objective(delta, joint, k, starts, via)

    # Which component to move: the loss is not convex in a mean (a path's closest point jumps), so
    # the largest gradient at delta = 0 is no sure pick; every component's whole Adam run at once
    # (vmap over k) and the one that ends lowest is.
    deltas, final_losses = jax.jit(jax.vmap(optimise))(jnp.arange(n_comp))
    k = int(jnp.argmin(final_losses))
    delta = deltas[k]

    adapted = move_mean(joint, k, delta)
    via_sq_after, end_sq_after = costs(adapted, starts, via, args.dt, n_steps)
    # The fitted SEDS model is checked as such; the adapted skill as a joint GMM, whose offsets
    # b_k carry float32 round-off of A_k mu_k (about 1e-4 mm/s), hence the tolerance.
    report_before = stability.check_stability(model, key=key_check)
    report_after = stability.check_stability(adapted, key=key_check, offset_tol=1e-3)
    seconds = time.perf_counter() - t0

    figures = dict(
        shape=args.shape, component=k, via=np.asarray(via), delta=np.asarray(delta),
        via_dist_before=np.sqrt(np.asarray(via_sq)), via_dist_after=np.sqrt(np.asarray(via_sq_after)),
        end_dist_before=np.sqrt(np.asarray(end_sq)), end_dist_after=np.sqrt(np.asarray(end_sq_after)),
        grad=np.asarray(grads[k]), component_grad_norms=np.asarray(grad_norms), final_losses=np.asarray(final_losses),
        via_sq_vmap=np.asarray(via_sq), via_sq_loop=via_sq_loop,
        stable_before=report_before.stable, stable_after=report_after.stable, seconds=seconds,
    )
    before, after = figures["via_dist_before"], figures["via_dist_after"]
    print(f"{args.shape}: K={n_comp}, {len(starts)} starts, {n_steps} Euler steps of {args.dt} s, "
          f"via-point {np.round(figures['via'], 1)} mm")
    print("  |grad| w.r.t. each component's mean: " + " ".join(f"{g:.3g}" for g in grad_norms))
    print("  loss after moving each one: " + " ".join(f"{v:.3g}" for v in final_losses)
          + f"; moving component {k}")
    print(f"  via-point distance  before {before.mean():6.2f} mm (max {before.max():.2f})   "
          f"after {after.mean():6.3f} mm (max {after.max():.3f})   {before.mean() / after.mean():.0f}x closer")
    print(f"  end-point distance  before {figures['end_dist_before'].max():.3f} mm   "
          f"after {figures['end_dist_after'].max():.3f} mm (max over starts)")
    print(f"  delta (mu_x, mu_xdot) = {np.round(figures['delta'], 2)}; vmap vs loop max difference "
          f"{np.max(np.abs(figures['via_sq_vmap'] - via_sq_loop)):.1e} mm^2")
    print(f"  fitted SEDS: {report_before}")
    print(f"  adapted:     {report_after}")
    print(f"  {seconds:.1f} s")
    return figures


if __name__ == "__main__":
    main()
