"""Does the autoencoder's latent encode where things are? Blob images and a linear probe.

Images: a Gaussian blob (sigma 3 px) at a uniform random centre in a C x 64 x 64 frame.
The autoencoder (default encoder, latent 50) trains on fresh images each step. Reported on
held-out images: reconstruction MSE before/after training, and the R^2 of a least-squares
linear map latent -> blob centre (fitted on 2000 images, scored on 500 others), for the
untrained and the trained encoder.

    python bench/ae_probe.py --steps 400 --batch 16 --out bench/results/ae_probe.json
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

from sacgmm_jax.rl import autoencoder as ae


def blob_images(key, n, channels, size, sigma=3.0):
    """(images (n, C, size, size) in [0, 1], centres (n, 2) in pixels)."""
    k_pos, k_col = jax.random.split(key)
    centres = jax.random.uniform(k_pos, (n, 2), minval=sigma, maxval=size - sigma)
    grid = jnp.arange(size) + 0.5
    d2 = (grid[None, :, None] - centres[:, 0, None, None]) ** 2 + (grid[None, None, :] - centres[:, 1, None, None]) ** 2
    blob = jnp.exp(-d2 / (2 * sigma**2))
    # Per-image colour for C > 1, so channels are not copies of each other.
    colour = jax.random.uniform(k_col, (n, channels), minval=0.3, maxval=1.0) if channels > 1 else jnp.ones((n, 1))
    return blob[:, None] * colour[:, :, None, None], centres


def probe_r2(z_fit, y_fit, z_test, y_test):
    """R^2 (averaged over outputs) of least squares y ~ [z, 1] fitted on one set, scored on another."""
    def design(z):
        return np.concatenate([z, np.ones((len(z), 1))], axis=1)

    w, *_ = np.linalg.lstsq(design(z_fit), y_fit, rcond=None)
    resid = y_test - design(z_test) @ w
    ss_tot = ((y_test - y_test.mean(axis=0)) ** 2).sum(axis=0)
    return float(np.mean(1 - (resid**2).sum(axis=0) / ss_tot))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--channels", type=int, default=1)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--latent", type=int, default=50)
    parser.add_argument("--features", type=int, nargs="+", default=[16, 32, 64])
    parser.add_argument("--patches", type=int, nargs="*", default=[2, 2, 2], help="none: strided convolutions")
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--lambda-z", type=float, default=1e-6)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "ae_probe.json")
    args = parser.parse_args()

    key = jax.random.key(0)
    k_init, k_fit, k_test, k_train = jax.random.split(key, 4)
    state = jax.jit(lambda k: ae.init_autoencoder(k, (args.channels, args.size, args.size), args.latent,
                                                  features=args.features, learning_rate=args.lr,
                                                  patches=args.patches))(k_init)
    x_fit, y_fit = blob_images(k_fit, 2000, args.channels, args.size)
    x_test, y_test = blob_images(k_test, 500, args.channels, args.size)

    encode = jax.jit(lambda s, x: s.encoder.apply(s.encoder_params, x))

    def evaluate(s):
        z_fit = np.concatenate([np.asarray(encode(s, x)) for x in jnp.split(x_fit, 10)])
        z_test = np.concatenate([np.asarray(encode(s, x)) for x in jnp.split(x_test, 5)])
        recon = np.concatenate([np.asarray(s.decoder.apply(s.decoder_params, jnp.asarray(z))) for z in np.split(z_test, 5)])
        return probe_r2(z_fit, np.asarray(y_fit), z_test, np.asarray(y_test)), float(np.mean((recon - np.asarray(x_test)) ** 2))

    r2_before, mse_before = evaluate(state)
    print(f"untrained: probe R^2 {r2_before:.3f}, held-out MSE {mse_before:.5f}", flush=True)

    @jax.jit
    def train_step(s, k):
        images, _ = blob_images(k, args.batch, args.channels, args.size)
        return ae.autoencoder_step(s, images, args.lambda_z)

    t0 = time.perf_counter()
    curve = []
    for i, k in enumerate(jax.random.split(k_train, args.steps)):
        state, m = train_step(state, k)
        if (i + 1) % 50 == 0:
            curve.append((i + 1, float(m["recon_loss"])))
            print(f"step {i + 1:5d}  train MSE {curve[-1][1]:.5f}  {time.perf_counter() - t0:.1f}s", flush=True)
    train_s = time.perf_counter() - t0

    r2_after, mse_after = evaluate(state)
    print(f"trained:   probe R^2 {r2_after:.3f}, held-out MSE {mse_after:.5f}")
    result = {
        "bench": "ae_probe",
        "device": jax.devices()[0].device_kind,
        "platform": platform.platform(),
        "jax": jax.__version__,
        "image": [args.channels, args.size, args.size],
        "latent": args.latent,
        "steps": args.steps,
        "batch": args.batch,
        "lr": args.lr,
        "lambda_z": args.lambda_z,
        "train_s": train_s,
        "heldout_mse_before": mse_before,
        "heldout_mse_after": mse_after,
        "probe_r2_before": r2_before,
        "probe_r2_after": r2_after,
        "passes_r2_0.9": r2_after > 0.9,
        "train_curve": curve,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
