"""Autoencoder (patch and strided-conv layers): shapes at the real sizes, the loss formula, the
patch layers against a direct convolution, and that training reconstructs."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sacgmm_jax.rl import autoencoder as ae


def blobs(key, n, channels, size):
    """(n, C, size, size) Gaussian blobs of radius ~size/10 at uniform random centres."""
    centres = jax.random.uniform(key, (n, 2), minval=0.2 * size, maxval=0.8 * size)
    grid = jnp.arange(size) + 0.5
    d2 = (grid[None, :, None] - centres[:, 0, None, None]) ** 2 + (grid[None, None, :] - centres[:, 1, None, None]) ** 2
    img = jnp.exp(-d2 / (2 * (size / 10) ** 2))
    return jnp.repeat(img[:, None], channels, axis=1)


@pytest.mark.parametrize("patches,features", [((4, 2), (32, 64)), ((), (32, 64, 128, 256))])
@pytest.mark.parametrize("channels,size", [(2, 32), (1, 64), (3, 84)])
def test_shapes_at_real_sizes(channels, size, patches, features):
    state = jax.eval_shape(lambda k: ae.init_autoencoder(k, (channels, size, size), latent_dim=16, features=features,
                                                         patches=patches), jax.random.key(0))
    images = jax.ShapeDtypeStruct((5, channels, size, size), jnp.float32)
    z = jax.eval_shape(state.encoder.apply, state.encoder_params, images)
    assert z.shape == (5, 16)
    recon = jax.eval_shape(state.decoder.apply, state.decoder_params, z)
    assert recon.shape == (5, channels, size, size)
    # Extra leading axes pass through.
    z2 = jax.eval_shape(state.encoder.apply, state.encoder_params, jax.ShapeDtypeStruct((2, 3, channels, size, size), jnp.float32))
    assert z2.shape == (2, 3, 16)


def test_patch_layer_is_a_convolution_with_kernel_equal_to_stride():
    """The first patch layer's output equals lax.conv with the same weights, kernel = stride = 4."""
    enc = ae.Encoder(latent_dim=4, features=(5,), patches=(4,))
    images = jax.random.uniform(jax.random.key(3), (2, 3, 16, 16))
    params = enc.init(jax.random.key(4), images)
    dense = params["params"]["Dense_0"]
    # Dense input order is (patch row, patch col, channel): the HWIO kernel of the same conv.
    kernel = dense["kernel"].reshape(4, 4, 3, 5)
    x = jnp.transpose(images, (0, 2, 3, 1)) - 0.5
    conv = jax.lax.conv_general_dilated(x, kernel, (4, 4), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                        precision="highest")
    expected = jax.nn.relu(conv + dense["bias"])
    with jax.default_matmul_precision("highest"):  # not TF32 on GPUs: the check is exact algebra
        _, inter = enc.apply(params, images, capture_intermediates=True)
    got = inter["intermediates"]["Dense_0"]["__call__"][0]
    np.testing.assert_allclose(np.asarray(jax.nn.relu(got)), np.asarray(expected), atol=1e-5)


def test_keypoints_are_the_softmax_weighted_pixel_centres():
    maps = jnp.full((1, 4, 8, 2), -1e4).at[0, 1, 5, 0].set(0.0).at[0, 3, 0, 1].set(0.0)
    np.testing.assert_allclose(ae.keypoints(maps), [[0.375, -0.875, -0.25, 0.75]], atol=1e-6)
    # equal responses everywhere: the image centre; a high temperature flattens a peak toward it
    np.testing.assert_allclose(ae.keypoints(jnp.zeros((1, 4, 8, 1))), [[0.0, 0.0]], atol=1e-6)
    peaked = jnp.zeros((1, 4, 8, 1)).at[0, 0, 7, 0].set(5.0)
    assert ae.keypoints(peaked, 100.0)[0, 0] < ae.keypoints(peaked, 1.0)[0, 0]
    # a sharp map of a blob: its keypoint is the blob's centre (within a pixel of 32)
    images = blobs(jax.random.key(5), 3, 1, 32)[:, 0]
    grid = (jnp.arange(32) + 0.5) / 32 * 2 - 1
    mass = jnp.sum(images, (1, 2))
    centres = jnp.stack([jnp.sum(images * grid[None, None, :], (1, 2)), jnp.sum(images * grid[None, :, None], (1, 2))], -1)
    np.testing.assert_allclose(ae.keypoints(50.0 * images[..., None]), centres / mass[:, None], atol=1 / 16)


@pytest.mark.parametrize("patches,features", [((2, 2), (8, 16)), ((), (8, 16))])
def test_spatial_softmax_encoder(patches, features):
    enc = ae.Encoder(latent_dim=6, features=features, patches=patches, spatial_softmax=True)
    images = blobs(jax.random.key(5), 2, 1, 32)
    params = enc.init(jax.random.key(6), images)
    z = enc.apply(params, images)
    assert z.shape == (2, 6) and np.all(np.abs(z) < 1)
    # the head reads 2 coordinates per channel of the last maps, and the temperature is learned
    assert params["params"]["Dense_2" if patches else "Dense_0"]["kernel"].shape == (2 * features[-1], 6)
    grads = jax.grad(lambda p: jnp.sum(enc.apply(p, images) ** 2))(params)
    assert float(jnp.abs(grads["params"]["log_temperature"])) > 0


def test_bad_layers_raise():
    with pytest.raises(ValueError, match="one positive patch size per layer"):
        ae.init_autoencoder(jax.random.key(0), (1, 32, 32), features=(8, 8), patches=(4,))
    with pytest.raises(ValueError, match="non-empty positive"):
        ae.init_autoencoder(jax.random.key(0), (1, 32, 32), features=())


@pytest.fixture(scope="module")
def small_ae():
    return ae.init_autoencoder(jax.random.key(0), (1, 32, 32), latent_dim=8, features=(16, 32), learning_rate=1e-3,
                               patches=(4, 2))


def test_loss_is_mse_plus_latent_penalty(small_ae):
    images = blobs(jax.random.key(1), 4, 1, 32)
    lam = 0.3
    loss, aux = ae.reconstruction_loss(
        small_ae.encoder, small_ae.decoder, small_ae.encoder_params, small_ae.decoder_params, images, lam
    )
    z = np.asarray(small_ae.encoder.apply(small_ae.encoder_params, images), np.float64)
    recon = np.asarray(small_ae.decoder.apply(small_ae.decoder_params, jnp.asarray(z, jnp.float32)), np.float64)
    mse = np.mean((recon - np.asarray(images, np.float64)) ** 2)
    l2 = np.mean(np.sum(z**2, axis=1))
    np.testing.assert_allclose(float(aux["recon_loss"]), mse, rtol=1e-5)
    np.testing.assert_allclose(float(loss), mse + lam * l2, rtol=1e-5)
    assert np.all(np.abs(z) < 1.0)  # tanh-bounded latent


def test_training_reduces_reconstruction_error(small_ae):
    images = blobs(jax.random.key(2), 32, 1, 32)
    step = jax.jit(ae.autoencoder_step)
    state, first = step(small_ae, images)
    for _ in range(60):
        state, m = step(state, images)
    assert np.isfinite(float(m["loss"]))
    assert float(m["recon_loss"]) < 0.5 * float(first["recon_loss"])


def test_bad_image_shape_raises():
    with pytest.raises(ValueError, match=r"\(C, H, W\)"):
        ae.init_autoencoder(jax.random.key(0), (32, 32))
    with pytest.raises(ValueError, match="too small"):
        ae.init_autoencoder(jax.random.key(0), (1, 4, 4))
    with pytest.raises(ValueError, match="latent_dim"):
        ae.init_autoencoder(jax.random.key(0), (1, 32, 32), latent_dim=0)
