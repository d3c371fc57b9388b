"""Can the sensor reveal the true target? A supervised probe of what SAC-GMM must learn.

SAC-GMM can only undo the target's observation error if its input determines the true target.
This trains the SAC image encoder (default patch encoder, latent 16) plus a small head, by plain
regression, to predict the true target relative to the gripper from the sensor image and the
gripper pose at reset, and reports the held-out RMSE per axis against the spread of the target
and the 10 mm observation noise. (Peg tactile images are blank until contact, so the probe is
for the cameras: lever depth, door RGB; `bench/tactile_probe.py` probes the peg at its contacts.)

    python bench/sensor_probe.py --env lever --episodes 2048 --steps 3000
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
import envs  # noqa: E402
from sacgmm_jax.rl import autoencoder as ae  # noqa: E402


class Probe(nn.Module):
    @nn.compact
    def __call__(self, image, pose):
        z = ae.Encoder(latent_dim=16)(image)
        return nn.Dense(3)(nn.relu(nn.Dense(64)(jnp.concatenate([z, 10.0 * pose], -1))))


def collect(env, n: int, batch: int = 256):
    reset = jax.jit(jax.vmap(lambda k: env.reset(k)))
    image = jax.jit(jax.vmap(env.sensor_image))
    out = {"image": [], "pose": [], "target": []}
    for i in range(n // batch):
        s = reset(jax.random.split(jax.random.key(i), batch))
        out["image"].append(np.asarray(image(s)))
        out["pose"].append(np.asarray(s.obs["pose"]))
        out["target"].append(np.asarray(s.info["target_true"]))
    return {k: np.concatenate(v) for k, v in out.items()}


def fit_regressor(net: nn.Module, image: np.ndarray, side: np.ndarray, y: np.ndarray, fit_idx: np.ndarray,
                  steps: int, batch: int = 128):
    """Params of `net(image, side)` fitted to `y` by Adam (1e-3) on the mean squared error, each
    step on `batch` rows drawn from `fit_idx`."""
    params = net.init(jax.random.key(0), image[:2].astype(np.float32), side[:2])
    opt = optax.adam(1e-3)
    opt_state = opt.init(params)

    @jax.jit
    def step(params, opt_state, image, side, target):
        loss, grad = jax.value_and_grad(lambda q: jnp.mean((net.apply(q, image, side) - target) ** 2))(params)
        updates, opt_state = opt.update(grad, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    rng = np.random.default_rng(0)
    for _ in range(steps):
        b = rng.choice(fit_idx, batch)
        params, opt_state, _ = step(params, opt_state, image[b].astype(np.float32), side[b], y[b])
    return params


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="lever", choices=["lever", "door"])
    p.add_argument("--episodes", type=int, default=2048)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--held-out", type=int, default=512)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    env = envs.make(args.env)
    t0 = time.perf_counter()
    data = collect(env, args.episodes)
    rel = data["target"] - data["pose"]
    mu, sd = rel.mean(0), rel.std(0) + 1e-6
    y = (rel - mu) / sd
    n_fit = len(y) - args.held_out
    net = Probe()
    params = fit_regressor(net, data["image"], data["pose"], y, np.arange(n_fit), args.steps)
    pred = np.asarray(net.apply(params, data["image"][n_fit:], data["pose"][n_fit:])) * sd + mu
    rmse = 1000 * np.sqrt(((pred - rel[n_fit:]) ** 2).mean(0))
    result = {"env": args.env, "episodes": args.episodes, "steps": args.steps,
              "target_minus_pose_std_mm": (1000 * sd).round(2).tolist(), "held_out_rmse_mm": rmse.round(2).tolist(),
              "wall_s": round(time.perf_counter() - t0, 1), "device": jax.devices()[0].device_kind}
    print(json.dumps(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
