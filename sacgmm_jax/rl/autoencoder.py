"""Convolutional autoencoder for C x H x W sensor images (tactile, depth, RGB).

Two layer kinds, chosen by `patches`:
- patch convolutions (default, `patches=(2, 2, 2)`): layer i is a convolution whose kernel equals
  its stride p_i (non-overlapping patches), computed as space-to-depth + a dense layer; the
  decoder mirrors it with dense + depth-to-space. Only matrix products, so it stays fast on
  XLA:CPU, inside `lax.scan` too (BENCHMARKS.md, "Convolutions inside a scan on the CPU"), and
  the full trainer runs on a laptop CPU.
- strided convolutions (`patches=()`): 4x4 stride-2 convolutions, the SAC-AE / DreamerV3 stack;
  the decoder uses x2 nearest-neighbour upsampling + 3x3 convolutions (no checkerboard
  artefacts) and crops to the input size.

Either way the encoder ends in a dense layer, LayerNorm and tanh (the SAC-AE / RAE head: a
bounded, normalised latent is easy for the critic to use). With `spatial_softmax` that head reads
the last feature maps' expected image coordinates instead of the flattened maps (a deep spatial
autoencoder, Finn et al. 2016): where things are becomes a near-linear function of the latent,
which the skill's corrections need (a 1 cm shift of the lever is ~1.5 pixels). Images are
(..., C, H, W) float in [0, 1], channel-first like the environments' observations; layout
conversion to NHWC happens inside. Sizes that the layers do not divide are zero-padded and the reconstruction cropped.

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

from sacgmm_jax.rl.networks import activation


def min_image_size(n_layers: int, patches: Sequence[int] = ()) -> int:
    """Smallest H, W the layers accept."""
    return max(8, math.prod(patches)) if patches else max(8, 2**n_layers)


def check_layers(features: Sequence[int], patches: Sequence[int]) -> None:
    if not features or any(int(f) < 1 for f in features):
        raise ValueError(f"encoder features must be non-empty positive channel counts, got {tuple(features)}")
    if patches and (len(patches) != len(features) or any(int(p) < 1 for p in patches)):
        raise ValueError(f"patches {tuple(patches)} must give one positive patch size per layer of features "
                         f"{tuple(features)} (or be empty for strided convolutions)")


def check_image_shape(shape: Sequence[int], n_layers: int, patches: Sequence[int] = ()) -> tuple[int, int, int]:
    """Validate a (C, H, W) image shape; returns it as a tuple of ints."""
    shape = tuple(int(s) for s in shape)
    if len(shape) != 3:
        raise ValueError(f"image shape must be (C, H, W), got {shape}")
    c, h, w = shape
    need = min_image_size(n_layers, patches)
    if c < 1 or min(h, w) < need:
        raise ValueError(f"image shape {shape} too small: need C >= 1 and H, W >= {need}")
    return shape


def _space_to_depth(x: jax.Array, p: int) -> jax.Array:
    """(B, H, W, C) -> (B, H/p, W/p, p*p*C): each p x p patch becomes one pixel's channels."""
    b, h, w, c = x.shape
    x = x.reshape(b, h // p, p, w // p, p, c).transpose(0, 1, 3, 2, 4, 5)
    return x.reshape(b, h // p, w // p, p * p * c)


def _depth_to_space(x: jax.Array, p: int) -> jax.Array:
    """Inverse of `_space_to_depth`."""
    b, h, w, pc = x.shape
    c = pc // (p * p)
    x = x.reshape(b, h, w, p, p, c).transpose(0, 1, 3, 2, 4, 5)
    return x.reshape(b, h * p, w * p, c)


def _padded_size(n: int, patches: Sequence[int]) -> int:
    m = math.prod(patches)
    return -(-n // m) * m


def _flatten_batch(x: jax.Array, n_event: int) -> tuple[jax.Array, tuple[int, ...]]:
    batch = x.shape[: x.ndim - n_event]
    return x.reshape((-1,) + x.shape[x.ndim - n_event :]), batch


class Encoder(nn.Module):
    """Image (..., C, H, W) in [0, 1] -> latent (..., latent_dim) in (-1, 1)."""

    latent_dim: int = 50
    features: Sequence[int] = (16, 32, 64)
    patches: Sequence[int] = (2, 2, 2)
    activation: str = "relu"
    spatial_softmax: bool = False

    @nn.compact
    def __call__(self, image: jax.Array) -> jax.Array:
        act = activation(self.activation)
        x, batch = _flatten_batch(image, 3)
        x = jnp.transpose(x, (0, 2, 3, 1)) - 0.5  # NCHW -> NHWC, centred pixels
        n = len(self.features)
        # The keypoint softmax reads the last layer's raw responses (a ReLU would flatten its peaks).
        last_act = (lambda y: y) if self.spatial_softmax else act
        if self.patches:
            h, w = x.shape[1:3]
            x = jnp.pad(x, ((0, 0), (0, _padded_size(h, self.patches) - h), (0, _padded_size(w, self.patches) - w),
                            (0, 0)))
            for i, (f, p) in enumerate(zip(self.features, self.patches)):
                x = (last_act if i == n - 1 else act)(nn.Dense(f)(_space_to_depth(x, p)))
        else:
            for i, f in enumerate(self.features):
                x = (last_act if i == n - 1 else act)(nn.Conv(f, (4, 4), strides=(2, 2), padding="SAME")(x))
        if self.spatial_softmax:
            log_temp = self.param("log_temperature", nn.initializers.zeros, ())
            x = keypoints(x, jnp.exp(log_temp))
        x = nn.Dense(self.latent_dim)(x.reshape((x.shape[0], -1)))
        z = jnp.tanh(nn.LayerNorm()(x))
        return z.reshape(batch + (self.latent_dim,))


def keypoints(maps: jax.Array, temperature: jax.Array | float = 1.0) -> jax.Array:
    """Spatial softmax: (B, H, W, C) maps -> (B, 2C) expected (x, y) of each channel's softmax over
    the pixels, in [-1, 1] (pixel centres; x to the right, y down)."""
    b, h, w, c = maps.shape
    p = jax.nn.softmax(maps.reshape(b, h * w, c) / temperature, axis=1).reshape(b, h, w, c)
    xs = (jnp.arange(w) + 0.5) / w * 2 - 1
    ys = (jnp.arange(h) + 0.5) / h * 2 - 1
    return jnp.concatenate([jnp.einsum("bhwc,w->bc", p, xs), jnp.einsum("bhwc,h->bc", p, ys)], axis=-1)


def _upsample2(x: jax.Array) -> jax.Array:
    """Nearest-neighbour x2 upsampling of NHWC maps."""
    return jnp.repeat(jnp.repeat(x, 2, axis=1), 2, axis=2)


class Decoder(nn.Module):
    """Latent (..., latent_dim) -> image (..., C, H, W), unbounded (a Gaussian mean)."""

    image_shape: tuple[int, int, int]
    features: Sequence[int] = (16, 32, 64)
    patches: Sequence[int] = (2, 2, 2)
    activation: str = "relu"

    @nn.compact
    def __call__(self, z: jax.Array) -> jax.Array:
        act = activation(self.activation)
        c, h, w = self.image_shape
        if self.patches:
            return self._patch_decode(z, act)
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

    def _patch_decode(self, z: jax.Array, act) -> jax.Array:
        c, h, w = self.image_shape
        m = math.prod(self.patches)
        h0, w0 = _padded_size(h, self.patches) // m, _padded_size(w, self.patches) // m
        x, batch = _flatten_batch(z, 1)
        x = act(nn.Dense(h0 * w0 * self.features[-1])(x)).reshape((-1, h0, w0, self.features[-1]))
        out_channels = (c,) + tuple(self.features[:-1])
        for i in reversed(range(len(self.patches))):
            p = self.patches[i]
            x = _depth_to_space(nn.Dense(p * p * out_channels[i])(x), p)
            if i > 0:
                x = act(x)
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
    return latent_reconstruction_loss(decoder, decoder_params, encoder.apply(encoder_params, images), images, lambda_z)


def latent_reconstruction_loss(
    decoder: Decoder, decoder_params, z: jax.Array, images: jax.Array, lambda_z: jax.Array | float
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """`reconstruction_loss` from the latents z (B, latent_dim) of `images`, for callers that use
    z for more than the reconstruction (one encoder pass, one backward pass through it)."""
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
    features: Sequence[int] = (16, 32, 64),
    learning_rate: float = 3e-5,
    patches: Sequence[int] = (2, 2, 2),
) -> AutoencoderState:
    """Fresh encoder/decoder parameters for (C, H, W) images and an Adam optimiser.

    patches=() selects the strided-convolution stack (e.g. features=(32, 64, 128, 256))."""
    features, patches = tuple(features), tuple(patches)
    check_layers(features, patches)
    image_shape = check_image_shape(image_shape, len(features), patches)
    if latent_dim < 1:
        raise ValueError(f"latent_dim must be >= 1, got {latent_dim}")
    encoder = Encoder(latent_dim, features, patches)
    decoder = Decoder(image_shape, features, patches)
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
