"""The mental autoencoder (mindjax.models.vae): shapes and dtypes at 64x64 and 224x224, jit/vmap,
finite gradients, the KL term against its closed form and a Monte-Carlo estimate, config checks."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mindjax.models import VAE, VAEConfig, gaussian_sample, kl_divergence
from model_helpers import numpy_params

SMALL = VAEConfig(image_size=64, latent_dim=16, channels=(8, 8, 16, 16))


@pytest.fixture(scope="module")
def small():
    vae = VAE(SMALL)
    params = vae.init(jax.random.key(0))
    frames = jax.random.uniform(jax.random.key(1), (4, 64, 64, 3))
    loss = jax.jit(lambda p, k, x: vae.loss(p, k, x, 4.0))
    grad = jax.jit(jax.grad(lambda p, k, x: vae.loss(p, k, x, 4.0)[0]))
    return vae, params, frames, loss, grad


@pytest.mark.parametrize("size", [64, 224])
def test_default_shapes_and_dtypes(size):
    vae = VAE(VAEConfig(image_size=size))
    params = numpy_params(vae)
    frames = jnp.full((1, size, size, 3), 0.5, jnp.float32)
    mu, logvar = jax.jit(vae.encode)(params, frames)
    assert mu.shape == logvar.shape == (1, 128) and mu.dtype == logvar.dtype == jnp.float32
    recon = jax.jit(vae.decode)(params, vae.sample(jax.random.key(2), mu, logvar))
    assert recon.shape == (1, size, size, 3) and recon.dtype == jnp.float32
    assert bool(jnp.all((recon >= 0) & (recon <= 1)))
    # four encoder convolutions
    assert sorted(k for k in params if k.startswith("enc_conv")) == [f"enc_conv{i}" for i in range(4)]


def test_loss_parts_jit_and_grad(small):
    vae, params, frames, loss, grad = small
    total, parts = loss(params, jax.random.key(3), frames)
    assert set(parts) == {"recon", "kl"}
    np.testing.assert_allclose(total, parts["recon"] + 4.0 * parts["kl"], rtol=1e-5)
    mu, logvar = vae.encode(params, frames)
    np.testing.assert_allclose(parts["kl"], jnp.mean(kl_divergence(mu, logvar)), rtol=1e-5)
    g = grad(params, jax.random.key(3), frames)
    leaves = jax.tree.leaves(g)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in leaves)
    assert any(float(jnp.abs(x).max()) > 0 for x in leaves)


def test_free_bits_charge_only_the_kl_above_them_per_dimension(small):
    vae, params, frames, *_ = small
    mu, logvar = (np.asarray(x, np.float64) for x in jax.jit(vae.encode)(params, frames))
    kl_d = (0.5 * (np.exp(logvar) + mu**2 - 1.0 - logvar)).mean(axis=0)  # NumPy, per dimension
    free = float(np.median(kl_d))  # half the dimensions under it, half over
    key = jax.random.key(3)
    loss = jax.jit(vae.loss)  # beta and free bits are inputs: one program for every call below
    plain, parts = loss(params, key, frames, 2.0, 0.0)
    freed, parts_f = loss(params, key, frames, 2.0, free)
    np.testing.assert_allclose(parts_f["kl"], kl_d.sum(), rtol=1e-5)  # the reported KL is the true one
    np.testing.assert_allclose(parts_f["recon"], parts["recon"], rtol=1e-6)
    np.testing.assert_allclose(freed, parts["recon"] + 2.0 * np.maximum(kl_d, free).sum(), rtol=1e-5)
    assert float(freed) > float(plain)  # the dimensions under `free` are charged `free`
    # the KL term's gradient (the loss at beta 1 less the loss at beta 0) vanishes when every
    # dimension is under its free bits, and is the plain KL's without them
    kl_grad = jax.jit(jax.grad(lambda p, fb: loss(p, key, frames, 1.0, fb)[0] - loss(p, key, frames, 0.0, 0.0)[0]))
    biggest = lambda g: max(float(jnp.abs(x).max()) for x in jax.tree.leaves(g))  # noqa: E731
    g_plain = biggest(kl_grad(params, 0.0))
    assert g_plain > 0
    assert biggest(kl_grad(params, float(kl_d.max()) + 1.0)) <= 1e-5 * g_plain


def test_vmap_and_unbatched_agree(small):
    vae, params, frames, *_ = small
    mu, _ = vae.encode(params, frames)
    mu_v, _ = jax.vmap(lambda f: vae.encode(params, f))(frames)
    mu_1, _ = vae.encode(params, frames[0])
    mu_2, _ = vae.encode(params, frames.reshape(2, 2, 64, 64, 3))
    np.testing.assert_allclose(mu_v, mu, atol=1e-5)
    np.testing.assert_allclose(mu_1, mu[0], atol=1e-5)
    np.testing.assert_allclose(mu_2.reshape(4, -1), mu, atol=1e-5)
    assert vae.decode(params, mu[0]).shape == (64, 64, 3)


def test_kl_closed_form_matches_numpy_and_monte_carlo():
    rng = np.random.default_rng(0)
    mu = rng.normal(size=(3, 6)).astype(np.float32)
    logvar = rng.uniform(-2, 1, size=(3, 6)).astype(np.float32)
    ref = 0.5 * np.sum(np.exp(logvar) + mu**2 - 1 - logvar, axis=-1)
    kl = kl_divergence(jnp.asarray(mu), jnp.asarray(logvar))
    np.testing.assert_allclose(kl, ref, rtol=1e-5)
    # Monte Carlo: E_q[log q(z) - log p(z)] with z drawn by the reparameterised sampler
    n = 200_000
    z = gaussian_sample(jax.random.key(7), jnp.broadcast_to(mu, (n,) + mu.shape), jnp.broadcast_to(logvar, (n,) + mu.shape))
    var = np.exp(logvar)
    log_q = -0.5 * ((z - mu) ** 2 / var + logvar + np.log(2 * np.pi))
    log_p = -0.5 * (z**2 + np.log(2 * np.pi))
    mc = np.asarray(jnp.mean(jnp.sum(log_q - log_p, axis=-1), axis=0))
    se = np.asarray(jnp.std(jnp.sum(log_q - log_p, axis=-1), axis=0)) / np.sqrt(n)
    np.testing.assert_allclose(mc, ref, atol=float(5 * se.max()) + 1e-3)
    # KL is 0 exactly at the prior
    assert float(kl_divergence(jnp.zeros(4), jnp.zeros(4))) == 0.0


def test_sample_statistics():
    mu = jnp.array([1.0, -2.0]); logvar = jnp.log(jnp.array([0.25, 4.0]))
    z = gaussian_sample(jax.random.key(1), jnp.broadcast_to(mu, (100_000, 2)), jnp.broadcast_to(logvar, (100_000, 2)))
    np.testing.assert_allclose(z.mean(0), mu, atol=0.03)
    np.testing.assert_allclose(z.var(0), [0.25, 4.0], rtol=0.03)


def test_bad_inputs_and_configs():
    vae = VAE(SMALL)
    params = None
    with pytest.raises(ValueError, match="image_size=64"):
        vae.encode(params, jnp.zeros((1, 32, 32, 3)))
    with pytest.raises(ValueError, match="latent_dim"):
        vae.decode(params, jnp.zeros((1, 5)))
    with pytest.raises(TypeError, match="jax.random.key"):
        vae.init(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="VAEConfig.image_size"):
        VAEConfig(image_size=60)
    with pytest.raises(ValueError, match="VAEConfig.channels"):
        VAEConfig(channels=(8, 8, 8))
    with pytest.raises(ValueError, match="VAEConfig.latent_dim"):
        VAEConfig(latent_dim=0)
    from mindjax.train.vae import VAEStageConfig

    with pytest.raises(ValueError, match="VAEStageConfig.free_bits"):
        VAEStageConfig(free_bits=-0.5)


def test_subpixel_upsampling_spans_transposed_convolution():
    """Each output pixel (2i+p, 2j+q) of a kernel-4 stride-2 SAME nn.ConvTranspose reads only inputs
    within the 3x3 window around (i, j): the window the sub-pixel 3x3 convolution gives each phase."""
    import flax.linen as nn

    deconv = nn.ConvTranspose(1, (4, 4), strides=(2, 2), padding="SAME")
    x = jnp.ones((1, 6, 6, 1))
    p = deconv.init(jax.random.key(0), x)
    p = jax.tree.map(lambda a: a + 1.0, p)  # no zero weights
    jac = jax.jacobian(lambda x: deconv.apply(p, x))(x)[0, :, :, 0, 0, :, :, 0]  # (12, 12, 6, 6)
    for oy in range(12):
        for ox in range(12):
            iy, ix = np.nonzero(np.asarray(jac[oy, ox]))
            assert np.all(np.abs(iy - oy // 2) <= 1) and np.all(np.abs(ix - ox // 2) <= 1), (oy, ox)
    # both decoder forms give frames of the right shape
    for mode in ("subpixel", "transpose"):
        v = VAE(VAEConfig(latent_dim=4, channels=(4, 4, 4, 4), upsample=mode))
        assert v.decode(v.init(jax.random.key(1)), jnp.zeros((2, 4))).shape == (2, 64, 64, 3)
    with pytest.raises(ValueError, match="VAEConfig.upsample"):
        VAEConfig(upsample="bilinear")


@pytest.mark.parametrize("kernel, channels, size", [(4, 3, 64), (4, 3, 14), (2, 3, 16), (6, 2, 16), (4, 16, 16)])
def test_down_convolution_is_a_stride_two_same_convolution(kernel, channels, size):
    """The encoders' DownConv2x (space-to-depth + matmul on the RGB layer, lax's convolution on
    deeper ones) is nn.Conv(stride 2, SAME): the same parameters from the same key, the same map."""
    import flax.linen as nn

    from mindjax.models._common import DownConv2x, conv_kernel_init

    x = jax.random.uniform(jax.random.key(2), (3, size, size, channels))
    ref = nn.Conv(5, (kernel, kernel), strides=(2, 2), padding="SAME", kernel_init=conv_kernel_init)
    ours = DownConv2x(5, kernel)
    p = ref.init(jax.random.key(3), x)
    assert jax.tree.map(np.shape, p) == jax.tree.map(np.shape, ours.init(jax.random.key(3), x))
    jax.tree.map(np.testing.assert_array_equal, p, ours.init(jax.random.key(3), x))
    p = jax.tree.map(lambda a: a + 0.5, p)  # a non-zero bias
    np.testing.assert_allclose(ours.apply(p, x), ref.apply(p, x), rtol=1e-5, atol=1e-5)
