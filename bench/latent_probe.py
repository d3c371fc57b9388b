"""Does a trained SAC-GMM run's image latent tell the target's observation error? A probe.

`sensor_probe.py` showed that the depth image *can* give the true target to ~2 mm (an encoder
trained by regression). This asks what the encoder a run actually learned (reconstruction +
critic) gives its actor: from the run's last checkpoint, the SAC inputs at N fresh resets
(state vector, image latent) and the error to undo, e = true target - observed target. Held-out
RMSE per axis (mm) of e predicted from
  - the state vector alone (ridge): the floor of what needs no sensor;
  - state + latent (ridge), and state + latent (an MLP, 3000 Adam steps): what the latent holds;
and the policy's own answer: the deterministic action's attractor shift (with `adapt_attractor`)
against e (RMSE and correlation per axis).

    python train.py --env lever --out runs/lever_s0
    python bench/latent_probe.py --run runs/lever_s0 --json runs/lever_s0/latent_probe.json
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from sacgmm_jax.refine import agents, trainer  # noqa: E402
from sacgmm_jax.experiment import checkpoint, config as config_lib, run as run_lib  # noqa: E402
from sacgmm_jax.rl import sac  # noqa: E402


def ridge_rmse(x, y, n_fit, lam=1e-3):
    """Held-out RMSE (per column of y) of a ridge fit on standardised x with a bias."""
    mu, sd = x[:n_fit].mean(0), x[:n_fit].std(0) + 1e-8
    z = np.concatenate([(x - mu) / sd, np.ones((len(x), 1))], 1)
    w = np.linalg.solve(z[:n_fit].T @ z[:n_fit] + lam * n_fit * np.eye(z.shape[1]), z[:n_fit].T @ y[:n_fit])
    return np.sqrt(((z[n_fit:] @ w - y[n_fit:]) ** 2).mean(0))


class Mlp(nn.Module):
    @nn.compact
    def __call__(self, x):
        return nn.Dense(3)(nn.relu(nn.Dense(128)(nn.relu(nn.Dense(128)(x)))))


def mlp_rmse(x, y, n_fit, steps=3000, batch=128):
    mu, sd = x[:n_fit].mean(0), x[:n_fit].std(0) + 1e-8
    ymu, ysd = y[:n_fit].mean(0), y[:n_fit].std(0) + 1e-8
    xs, ys = (x - mu) / sd, (y - ymu) / ysd
    net, opt = Mlp(), optax.adam(1e-3)
    params = net.init(jax.random.key(0), xs[:1])
    opt_state = opt.init(params)

    @jax.jit
    def step(params, opt_state, xb, yb):
        grad = jax.grad(lambda p: jnp.mean((net.apply(p, xb) - yb) ** 2))(params)
        updates, opt_state = opt.update(grad, opt_state, params)
        return optax.apply_updates(params, updates), opt_state

    rng = np.random.default_rng(0)
    for _ in range(steps):
        b = rng.integers(0, n_fit, batch)
        params, opt_state = step(params, opt_state, xs[b], ys[b])
    pred = np.asarray(net.apply(params, xs[n_fit:])) * ysd + ymu
    return np.sqrt(((pred - y[n_fit:]) ** 2).mean(0))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="a train.py output directory with checkpoints/")
    p.add_argument("--episodes", type=int, default=1024)
    p.add_argument("--held-out", type=int, default=256)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    t0 = time.perf_counter()
    run_dir = Path(args.run)
    cfg = config_lib.load_yaml(trainer.TrainConfig(), run_dir / "config.yaml")
    if not cfg.sensor or cfg.agent != "sacgmm":
        raise ValueError(f"{run_dir} is not a SAC-GMM run with a sensor (agent {cfg.agent}, sensor {cfg.sensor})")
    program = run_lib.prepare(cfg)
    template = program.init(jax.random.key(0))
    restored = checkpoint.restore_latest(checkpoint.manager(run_dir / "checkpoints"), template,
                                         older=trainer.without_kept_policy(template))
    if restored is None:
        raise ValueError(f"{run_dir}/checkpoints holds no checkpoint")
    step, ts = restored
    agent = ts.agent
    env = program.env
    nets = sac._nets(agent)
    scale = sac.state_scale(agent)

    @jax.jit
    def inputs(keys):
        s = jax.vmap(env.reset)(keys)
        obs = jax.vmap(lambda x: agents.sac_obs(env, x, True, cfg.time_aware))(s)
        latent = nets.encoder.apply(agent.params["encoder"], obs["image"])
        return obs["state"], latent, sac.act(agent, obs, jax.random.key(0), True), \
            s.info["target_true"] - s.obs["target"]

    parts = [jax.device_get(inputs(jax.random.split(jax.random.key(10_000 + i), args.batch)))
             for i in range(args.episodes // args.batch)]
    state, latent, action, err = (np.concatenate(x).astype(np.float64) for x in zip(*parts))
    err_mm = 1000 * err
    n_fit = len(err) - args.held_out
    both = np.concatenate([state, latent], 1)
    result = {
        "run": str(run_dir), "checkpoint": int(step), "episodes": len(err), "held_out": args.held_out,
        "error_std_mm": err_mm.std(0).round(2).tolist(),
        "rmse_mm": {
            "state, ridge": ridge_rmse(state, err_mm, n_fit).round(2).tolist(),
            "state + latent, ridge": ridge_rmse(both, err_mm, n_fit).round(2).tolist(),
            "state + latent, MLP": mlp_rmse(both, err_mm, n_fit).round(2).tolist(),
        },
        "latent_dim": int(latent.shape[1]),
    }
    d = cfg.delta
    if d.adapt_attractor:  # the action's last 3 entries (adapt.action_dim's order)
        shift_mm = 1000 * d.attractor_scale * action[:, -3:]
        result["policy_attractor_shift"] = {
            "rmse_mm": np.sqrt(((shift_mm - err_mm) ** 2).mean(0)).round(2).tolist(),
            "corr": [round(float(np.corrcoef(shift_mm[:, i], err_mm[:, i])[0, 1]), 3) for i in range(3)],
            "mean_mm": shift_mm.mean(0).round(2).tolist(),
            "std_mm": shift_mm.std(0).round(2).tolist(),
        }
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    result["device"] = jax.devices()[0].device_kind
    print(json.dumps(result, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
