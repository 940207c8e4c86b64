"""The mental autoencoder: a beta-VAE over egocentric RGB frames (paper, Sec. 3.1).

Encoder: 4 stride-2 convolutions (kernel 4, ReLU) from a (S, S, 3) frame to a
(S/16, S/16, C) map, then two linear heads for mu and log-variance of the
`latent_dim`-d code m_t (128 in the paper). Decoder: a linear layer back to the
(S/16, S/16, C) map, then 4 stride-2 transposed convolutions to a (S, S, 3)
frame in [0, 1] (sigmoid). The transposed convolutions are computed in their
sub-pixel form by default (`upsample="subpixel"`, see `_common.UpConv2x`: a
3x3 convolution + depth-to-space, which spans every kernel-4 stride-2
transposed convolution and trains much faster on CPU, docs/log.md); `upsample="transpose"`
uses `nn.ConvTranspose`. S is 64 by default; 224 (the paper's size) works, any
multiple of 16 does.

    vae = VAE(VAEConfig())
    params = vae.init(jax.random.key(0))
    mu, logvar = vae.encode(params, frames)          # frames (..., S, S, 3) float32 in [0, 1]
    m = vae.sample(key, mu, logvar)                  # reparameterised draw
    recon = vae.decode(params, m)                    # (..., S, S, 3)
    total, parts = vae.loss(params, key, frames, beta, free_bits)

Loss (per frame, then averaged over the batch): recon = sum over pixels of the
squared error; kl = KL(N(mu, diag exp(logvar)) || N(0, I)) in closed form,
summed over latent dimensions; total = recon + beta * sum_d max(kl_d, free_bits),
kl_d the batch mean of dimension d's KL. `free_bits` (nats per dimension, 0: the
plain beta-VAE) is the "free bits" of Kingma et al. (2016): a dimension whose KL
is under it costs nothing, so the encoder is not pushed to switch it off before
the decoder has learnt to use it (posterior collapse).
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from mindjax import checks
from mindjax.models import _common as C


@dataclasses.dataclass(frozen=True)
class VAEConfig:
    image_size: int = 64  # frames are (image_size, image_size, 3); a multiple of 16
    latent_dim: int = 128  # N_m of the paper
    channels: tuple[int, ...] = (32, 64, 128, 256)  # the 4 encoder convolutions (decoder mirrors them)
    kernel: int = 4
    upsample: str = "subpixel"  # decoder's stride-2 transposed convolutions: "subpixel" form or "transpose" (nn.ConvTranspose)
    logvar_clip: float = 20.0  # |logvar| is soft-clipped to this (tanh), so exp(logvar) never overflows

    def __post_init__(self):
        checks.positive_int(self, "image_size", "latent_dim", "kernel")
        checks.positive_ints(self, "channels", exact_len=4)
        if self.image_size % 16:
            checks.bad(self, "image_size", "must be a multiple of 16 (4 stride-2 convolutions)")
        checks.number(self, "logvar_clip")
        checks.one_of(self, "upsample", C.UPSAMPLE_MODES)

    @property
    def map_size(self) -> int:
        return self.image_size // 16


class _VAEModule(nn.Module):
    config: VAEConfig

    def setup(self):
        c = self.config
        self.enc = [C.DownConv2x(ch, c.kernel, name=f"enc_conv{i}") for i, ch in enumerate(c.channels)]
        self.mu = nn.Dense(c.latent_dim, name="mu")
        self.logvar = nn.Dense(c.latent_dim, name="logvar")
        self.dec_in = nn.Dense(c.map_size * c.map_size * c.channels[-1], name="dec_in")
        dec_ch = tuple(reversed(c.channels[:-1])) + (3,)
        self.dec = [C.UpConv2x(ch, c.kernel, c.upsample, name=f"dec_up{i}") for i, ch in enumerate(dec_ch)]

    def encode(self, frames):
        x, lead = C.flatten_images(frames)
        for conv in self.enc:
            x = nn.relu(conv(x))
        x = x.reshape((x.shape[0], -1))
        mu = self.mu(x)
        clip = self.config.logvar_clip
        logvar = clip * jnp.tanh(self.logvar(x) / clip)
        return C.unflatten(mu, lead), C.unflatten(logvar, lead)

    def decode(self, m):
        c = self.config
        lead = m.shape[:-1]
        x = nn.relu(self.dec_in(m.reshape((-1, m.shape[-1]))))
        x = x.reshape((-1, c.map_size, c.map_size, c.channels[-1]))
        for i, deconv in enumerate(self.dec):
            x = deconv(x)
            if i < len(self.dec) - 1:
                x = nn.relu(x)
        return C.unflatten(nn.sigmoid(x), lead)

    def __call__(self, frames):
        mu, _ = self.encode(frames)
        return self.decode(mu)


def kl_divergence(mu, logvar):
    """Closed-form KL(N(mu, diag exp(logvar)) || N(0, I)), summed over the last axis."""
    return 0.5 * jnp.sum(jnp.exp(logvar) + mu**2 - 1.0 - logvar, axis=-1)


def gaussian_sample(key, mu, logvar):
    """mu + exp(logvar / 2) * eps, eps ~ N(0, I): the reparameterised draw of m_t."""
    C.require_key(key, "vae.sample")
    eps = jax.random.normal(key, mu.shape, mu.dtype)
    return mu + jnp.exp(0.5 * logvar) * eps


@dataclasses.dataclass(frozen=True)
class VAE(C.PureModel):
    """The beta-VAE as pure functions over an explicit parameter pytree."""

    config: VAEConfig = VAEConfig()

    @property
    def module(self) -> _VAEModule:
        return _VAEModule(self.config)

    def _init_params(self, key):
        s = self.config.image_size
        return self.module.init(key, jnp.zeros((1, s, s, 3), jnp.float32))["params"]

    def encode(self, params, frames):
        """frames (..., S, S, 3) float32 in [0, 1] -> (mu, logvar), each (..., latent_dim)."""
        C.check_image("VAE.encode", frames, self.config.image_size, "VAEConfig")
        return self.module.apply({"params": params}, jnp.asarray(frames, jnp.float32), method=_VAEModule.encode)

    def sample(self, key, mu, logvar):
        return gaussian_sample(key, mu, logvar)

    def decode(self, params, m):
        """m (..., latent_dim) -> frames (..., S, S, 3) in [0, 1]."""
        C.check_last_dim("VAE.decode", "m", m, self.config.latent_dim, "VAEConfig.latent_dim")
        return self.module.apply({"params": params}, jnp.asarray(m, jnp.float32), method=_VAEModule.decode)

    def loss(self, params, key, frames, beta=1.0, free_bits=0.0):
        """(total, {"recon", "kl"}): batch means of the per-frame sum-of-squares error and closed-form
        KL; total = recon + beta * sum_d max(batch mean KL of dimension d, free_bits)."""
        mu, logvar = self.encode(params, frames)
        m = gaussian_sample(key, mu, logvar)
        recon = self.decode(params, m)
        rec = jnp.mean(jnp.sum((recon - frames) ** 2, axis=(-3, -2, -1)))
        kl_d = 0.5 * (jnp.exp(logvar) + mu**2 - 1.0 - logvar)
        kl_d = jnp.mean(kl_d.reshape(-1, kl_d.shape[-1]), axis=0)  # (latent_dim,)
        kl = jnp.sum(kl_d)
        return rec + beta * jnp.sum(jnp.maximum(kl_d, free_bits)), {"recon": rec, "kl": kl}
