"""Convolutional autoencoder for C x H x W sensor images (tactile, depth, RGB).

The encoder is a stack of stride-2 convolutions, a dense layer, LayerNorm and tanh (the
SAC-AE / RAE head: a bounded, normalised latent is easy for the critic to use). The decoder
mirrors it with x2 nearest-neighbour upsampling + 3x3 convolutions (its gradient ran ~5x
faster on XLA:CPU than with stride-2 transposed convolutions, and it has no checkerboard
artefacts) and crops to the input size, so any H, W >= 8 work (32, 64, 84 are tested). Images are (..., C, H, W) float in [0, 1], channel-first like
the environments' observations; layout conversion to NHWC happens inside.

The training objective is the paper's reconstruction loss: a unit-variance Gaussian
log-likelihood (mean squared error) plus lambda_z * ||z||^2 on the latent.
"""
from __future__ import annotations

import math
from typing import Sequence

import jax
import jax.numpy as jnp
import optax
from flax import linen as nn
from flax import struct

from sacgmm_jax.networks import activation


def check_image_shape(shape: Sequence[int], n_layers: int) -> tuple[int, int, int]:
    """Validate a (C, H, W) image shape; returns it as a tuple of ints."""
    shape = tuple(int(s) for s in shape)
    if len(shape) != 3:
        raise ValueError(f"image shape must be (C, H, W), got {shape}")
    c, h, w = shape
    if c < 1 or min(h, w) < 8 or min(h, w) < 2**n_layers:
        raise ValueError(
            f"image shape {shape} too small: need C >= 1 and H, W >= max(8, 2**{n_layers})"
        )
    return shape


def _flatten_batch(x: jax.Array, n_event: int) -> tuple[jax.Array, tuple[int, ...]]:
    batch = x.shape[: x.ndim - n_event]
    return x.reshape((-1,) + x.shape[x.ndim - n_event :]), batch


class Encoder(nn.Module):
    """Image (..., C, H, W) in [0, 1] -> latent (..., latent_dim) in (-1, 1)."""

    latent_dim: int = 50
    features: Sequence[int] = (32, 64, 128, 256)
    activation: str = "relu"

    @nn.compact
    def __call__(self, image: jax.Array) -> jax.Array:
        act = activation(self.activation)
        x, batch = _flatten_batch(image, 3)
        x = jnp.transpose(x, (0, 2, 3, 1)) - 0.5  # NCHW -> NHWC, centred pixels
        for f in self.features:
            x = act(nn.Conv(f, (4, 4), strides=(2, 2), padding="SAME")(x))
        x = nn.Dense(self.latent_dim)(x.reshape((x.shape[0], -1)))
        z = jnp.tanh(nn.LayerNorm()(x))
        return z.reshape(batch + (self.latent_dim,))


def _upsample2(x: jax.Array) -> jax.Array:
    """Nearest-neighbour x2 upsampling of NHWC maps."""
    return jnp.repeat(jnp.repeat(x, 2, axis=1), 2, axis=2)


class Decoder(nn.Module):
    """Latent (..., latent_dim) -> image (..., C, H, W), unbounded (a Gaussian mean)."""

    image_shape: tuple[int, int, int]
    features: Sequence[int] = (32, 64, 128, 256)
    activation: str = "relu"

    @nn.compact
    def __call__(self, z: jax.Array) -> jax.Array:
        act = activation(self.activation)
        c, h, w = self.image_shape
        n = len(self.features)
        # Spatial size after the encoder's n stride-2 SAME convolutions.
        h0, w0 = h, w
        for _ in range(n):
            h0, w0 = math.ceil(h0 / 2), math.ceil(w0 / 2)
        x, batch = _flatten_batch(z, 1)
        x = act(nn.Dense(h0 * w0 * self.features[-1])(x))
        x = x.reshape((-1, h0, w0, self.features[-1]))
        for f in reversed(self.features[:-1]):
            x = act(nn.Conv(f, (3, 3), padding="SAME")(_upsample2(x)))
        x = nn.Conv(c, (3, 3), padding="SAME")(_upsample2(x))
        x = jnp.transpose(x[:, :h, :w, :], (0, 3, 1, 2))
        return x.reshape(batch + (c, h, w))


def reconstruction_loss(
    encoder: Encoder,
    decoder: Decoder,
    encoder_params,
    decoder_params,
    images: jax.Array,
    lambda_z: jax.Array | float,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Paper's L_r: per-pixel MSE (Gaussian NLL up to constants) + lambda_z * E||z||^2.

    images: (B, C, H, W) in [0, 1]. Returns the scalar loss and {"recon_loss", "latent_l2"}.
    """
    z = encoder.apply(encoder_params, images)
    recon = decoder.apply(decoder_params, z)
    mse = jnp.mean((recon - images) ** 2)
    latent_l2 = jnp.mean(jnp.sum(z**2, axis=-1))
    return mse + lambda_z * latent_l2, {"recon_loss": mse, "latent_l2": latent_l2}


@struct.dataclass
class AutoencoderState:
    """A standalone autoencoder with its Adam state (for pre-training and probes)."""

    encoder_params: dict
    decoder_params: dict
    opt_state: optax.OptState
    encoder: Encoder = struct.field(pytree_node=False)
    decoder: Decoder = struct.field(pytree_node=False)
    optimizer: optax.GradientTransformation = struct.field(pytree_node=False)


def init_autoencoder(
    key: jax.Array,
    image_shape: Sequence[int],
    latent_dim: int = 50,
    features: Sequence[int] = (32, 64, 128, 256),
    learning_rate: float = 3e-5,
) -> AutoencoderState:
    """Fresh encoder/decoder parameters for (C, H, W) images and an Adam optimiser."""
    image_shape = check_image_shape(image_shape, len(features))
    if latent_dim < 1:
        raise ValueError(f"latent_dim must be >= 1, got {latent_dim}")
    features = tuple(features)
    encoder = Encoder(latent_dim, features)
    decoder = Decoder(image_shape, features)
    k_enc, k_dec = jax.random.split(key)
    enc_params = encoder.init(k_enc, jnp.zeros(image_shape))
    dec_params = decoder.init(k_dec, jnp.zeros((latent_dim,)))
    optimizer = optax.adam(learning_rate)
    opt_state = optimizer.init((enc_params, dec_params))
    return AutoencoderState(enc_params, dec_params, opt_state, encoder, decoder, optimizer)


def autoencoder_step(
    state: AutoencoderState, images: jax.Array, lambda_z: float = 1e-6
) -> tuple[AutoencoderState, dict[str, jax.Array]]:
    """One Adam step on `reconstruction_loss` for a batch images (B, C, H, W)."""

    def loss_fn(params):
        return reconstruction_loss(state.encoder, state.decoder, *params, images, lambda_z)

    params = (state.encoder_params, state.decoder_params)
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
    updates, opt_state = state.optimizer.update(grads, state.opt_state, params)
    enc_params, dec_params = optax.apply_updates(params, updates)
    new_state = state.replace(encoder_params=enc_params, decoder_params=dec_params, opt_state=opt_state)
    return new_state, {"loss": loss, **aux}
