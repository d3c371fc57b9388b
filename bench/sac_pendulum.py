"""Does SAC learn? Pendulum-v1, 20K environment steps, several seeds as ONE vmapped program.

The first `random_steps` steps act uniformly at random and do not update; then one
gradient step per env step (SB3 `train_freq=1, gradient_steps=1`). Learning rates are the
RL-Zoo Pendulum setting (1e-3; everything else SB3/paper defaults: batch 256, 2 x 256,
gamma 0.99, tau 0.005, auto-alpha from 1.0). The SB3 zoo reports about -176 +/- 64 at 20K.
After each chunk every seed is evaluated with the deterministic policy.

    python bench/sac_pendulum.py --seeds 5 --steps 20000 --out bench/results/sac_pendulum.json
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

from envs.pendulum import Pendulum
from sacgmm_jax.rl import sac, single_env_loop as sac_loop


def make_train(env, config, loop, chunk):
    """Jitted, seed-vmapped pieces of `train(key, hparams)`: init, warm-up, a learning chunk, eval."""
    init = jax.jit(jax.vmap(lambda k, hp: sac_loop.init(k, env, config, loop, hp)))
    warmup = jax.jit(jax.vmap(lambda s: sac_loop.run(s, env, loop, loop.random_steps, learn=False)))
    learn = jax.jit(jax.vmap(lambda s: sac_loop.run(s, env, loop, chunk, learn=True)))
    evaluate = jax.jit(jax.vmap(lambda a, k: sac_loop.evaluate(a, env, k, 10)))
    return init, warmup, learn, evaluate


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--chunk", type=int, default=1000)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "sac_pendulum.json")
    args = parser.parse_args()

    env = Pendulum()
    # the SAC of the paper's code (the figures in BENCHMARKS.md were measured with it)
    config = sac.SacConfig(latent_dim=50, init_alpha=1.0, ae_lr=3e-5, critic_layer_norm=False, normalize_state=False)
    loop = sac_loop.LoopConfig(buffer_capacity=args.steps, random_steps=1000)
    if (args.steps - loop.random_steps) % args.chunk:
        raise ValueError(f"steps - random_steps ({args.steps - loop.random_steps}) must be a multiple of chunk {args.chunk}")
    hp_one = sac.SacHparams.from_config(config, actor_lr=args.lr, critic_lr=args.lr, alpha_lr=args.lr)
    hparams = jax.tree.map(lambda x: jnp.broadcast_to(x, (args.seeds,)), hp_one)
    keys = jax.random.split(jax.random.key(0), args.seeds)
    init, warmup, learn, evaluate = make_train(env, config, loop, args.chunk)

    t0 = time.perf_counter()
    state = init(keys, hparams)
    state, log = warmup(state)
    steps, eval_curve, train_curve = [], [], []
    train_returns = [np.asarray(log["episode_return"])]
    n_chunks = (args.steps - loop.random_steps) // args.chunk
    for i in range(n_chunks):
        state, log = learn(state)
        eval_keys = jax.random.split(jax.random.key(1000 + i), args.seeds)
        returns = np.asarray(evaluate(state.agent, eval_keys))  # (seeds, 10)
        train_returns.append(np.asarray(log["episode_return"]))
        steps.append(loop.random_steps + (i + 1) * args.chunk)
        eval_curve.append(returns.mean(axis=1))
        ep = np.asarray(log["episode_return"])
        train_curve.append(np.nanmean(ep, axis=1))
        print(f"step {steps[-1]:6d}  eval {np.round(eval_curve[-1], 1)}  alpha "
              f"{np.round(np.asarray(log['alpha'][:, -1]), 3)}  {time.perf_counter() - t0:6.1f}s", flush=True)
    wall = time.perf_counter() - t0

    eval_curve, train_curve = np.stack(eval_curve, axis=1), np.stack(train_curve, axis=1)  # (seeds, chunks)
    all_train = np.concatenate(train_returns, axis=1)
    last5 = np.array([r[~np.isnan(r)][-5:].mean() for r in all_train])
    result = {
        "bench": "sac_pendulum",
        "device": jax.devices()[0].device_kind,
        "platform": platform.platform(),
        "jax": jax.__version__,
        "seeds": args.seeds,
        "env_steps": args.steps,
        "learning_rate": args.lr,
        "wall_s": wall,
        "final_eval_return_per_seed": eval_curve[:, -1].tolist(),
        "final_eval_return_mean": float(eval_curve[:, -1].mean()),
        "last5_train_episodes_per_seed": last5.tolist(),
        "passes_minus_200": bool(eval_curve[:, -1].mean() >= -200),
        "steps": steps,
        "eval_curve": eval_curve.tolist(),
        "train_curve": train_curve.tolist(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(json.dumps({k: v for k, v in result.items() if not k.endswith("curve") and k != "steps"}, indent=1))
    plot(steps, eval_curve, train_curve, args.out.with_suffix(".png"))


def plot(steps, eval_curve, train_curve, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, (e, t) in enumerate(zip(eval_curve, train_curve)):
        ax.plot(steps, e, color=f"C{i}", label=f"seed {i} (eval)")
        ax.plot(steps, t, color=f"C{i}", alpha=0.35, linestyle="--")
    ax.plot(steps, eval_curve.mean(axis=0), color="k", linewidth=2.5, label="mean eval")
    ax.axhline(-200, color="r", linestyle=":", label="-200 target")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode return")
    ax.set_title("SAC on Pendulum-v1 (solid: deterministic eval, 10 episodes; dashed: training episodes)")
    ax.title.set_fontsize(9)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
