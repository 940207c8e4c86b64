"""The imagery model: an LSTM with a mixture-density head over the mental code (paper, Sec. 3.2).

    m'_{t+1}, h_{t+1} <- Imagery(m_t, h_t, a_t)

One LSTM layer (512 units) reads (m_t, one_hot(a_t)); a linear mixture-density
head maps its output to, per latent dimension, `num_mixtures` (5) diagonal
Gaussians: logits, means and scales. The model predicts the code of a *future*
frame, not the next one; the training pairs are built by the trainer
(mindjax.train.imagery). `ImageryConfig.stepping` says which future and when the
model steps:
- "action" (the default): it steps at every primitive action and predicts the code
  `imagery.ahead` (k, 5) actions on, m_{t+k};
- "planner" (the paper's): it steps at the planner's steps only (its carry is held
  over the controller's repeats: `observe(..., steps=)`) and predicts the code at
  the next planner step, 1 to `max_repeats` (5) actions on.
The LSTM's hidden state h is what the MIND navigator reads (`hidden(carry)`).

Numerical stability, as the paper insists:
- the mixture log-likelihood uses log-softmax and log-sum-exp over components;
- scales are ELU(x) + 1 (not exp), plus `min_scale` (1e-6) so they never reach 0;
- `log_prob` stays finite, with finite gradients, for latents, means and logits
  up to +-1e4 and scales down to 1e-6 (tested).

    im = ImageryModel(ImageryConfig())
    params = im.init(key)
    carry = im.initial_carry((batch,))
    carry, mix = im.step(params, carry, m_t, a_t)    # mix: Mixture, fields (batch, latent_dim, num_mixtures)
    ll = log_prob(mix, m_next)                       # (batch,) log-likelihood, summed over latent dims
    m_pred = sample(key, mix, temperature=1.0)       # (batch, latent_dim)
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp

from mindjax import checks
from mindjax.models import _common as C

_LOG_SQRT_2PI = 0.5 * float(jnp.log(2 * jnp.pi))
STEPPINGS = ("action", "planner")  # ImageryConfig.stepping


@dataclasses.dataclass(frozen=True)
class ImageryConfig:
    latent_dim: int = 128  # size of the mental code m (VAEConfig.latent_dim)
    hidden: int = 512  # LSTM units
    num_mixtures: int = 5  # Gaussians per latent dimension
    num_actions: int = 4  # forward, turn left, turn right, stop
    min_scale: float = 1e-6  # added to ELU(x) + 1
    stepping: str = "action"  # "action": every primitive action, k ahead; "planner": planner steps (the paper's)

    def __post_init__(self):
        checks.positive_int(self, "latent_dim", "hidden", "num_mixtures", "num_actions")
        checks.number(self, "min_scale")
        checks.one_of(self, "stepping", STEPPINGS)


@flax.struct.dataclass
class Mixture:
    """A diagonal Gaussian mixture per latent dimension: each field (..., latent_dim, num_mixtures)."""

    logits: jax.Array  # unnormalised component log-weights
    mean: jax.Array
    scale: jax.Array  # standard deviations, > 0

    @property
    def log_weights(self):
        return jax.nn.log_softmax(self.logits, axis=-1)


def positive_scale(x, min_scale: float = 1e-6):
    """ELU(x) + 1 + min_scale: positive, linear for x > 0, never below min_scale."""
    return nn.elu(x) + 1.0 + min_scale


def mixture_from_raw(raw, latent_dim: int, num_mixtures: int, min_scale: float = 1e-6) -> Mixture:
    """The head's raw output (..., latent_dim * num_mixtures * 3) -> Mixture."""
    r = raw.reshape(raw.shape[:-1] + (latent_dim, 3, num_mixtures))
    return Mixture(logits=r[..., 0, :], mean=r[..., 1, :], scale=positive_scale(r[..., 2, :], min_scale))


def component_log_prob(mix: Mixture, m):
    """log pi_k + log N(m_d; mu_dk, sigma_dk): (..., latent_dim, num_mixtures)."""
    m = jnp.asarray(m, jnp.float32)[..., None]
    z = (m - mix.mean) / mix.scale
    return mix.log_weights - 0.5 * z * z - jnp.log(mix.scale) - _LOG_SQRT_2PI


def log_prob_per_dim(mix: Mixture, m):
    """log p(m_d) per latent dimension (..., latent_dim), log-sum-exp over components."""
    return jax.nn.logsumexp(component_log_prob(mix, m), axis=-1)


def log_prob(mix: Mixture, m):
    """Per-sample log-likelihood of codes m (..., latent_dim) under the mixture: (...,)."""
    return jnp.sum(log_prob_per_dim(mix, m), axis=-1)


def mean(mix: Mixture):
    """E[m] per dimension: sum_k pi_k mu_k."""
    return jnp.sum(jax.nn.softmax(mix.logits, axis=-1) * mix.mean, axis=-1)


def variance(mix: Mixture):
    """Var[m] per dimension: sum_k pi_k (sigma_k^2 + mu_k^2) - E[m]^2."""
    w = jax.nn.softmax(mix.logits, axis=-1)
    return jnp.sum(w * (mix.scale**2 + mix.mean**2), axis=-1) - mean(mix) ** 2


def sample(key, mix: Mixture, temperature: float = 1.0):
    """Draw m' (..., latent_dim): a component per dimension from softmax(logits / T), then
    mu + sigma * sqrt(T) * eps (the World-Models temperature). T = 1 samples the mixture itself."""
    C.require_key(key, "imagery.sample")
    if checks.is_concrete(temperature) and not float(temperature) > 0:
        raise ValueError(f"imagery.sample: temperature must be > 0 (got {temperature!r})")
    kc, kn = jax.random.split(key)
    t = jnp.asarray(temperature, jnp.float32)
    k = jax.random.categorical(kc, mix.logits / t, axis=-1)  # (..., latent_dim)
    mu = jnp.take_along_axis(mix.mean, k[..., None], axis=-1)[..., 0]
    sd = jnp.take_along_axis(mix.scale, k[..., None], axis=-1)[..., 0]
    return mu + sd * jnp.sqrt(t) * jax.random.normal(kn, mu.shape, mu.dtype)


class _ImageryModule(nn.Module):
    config: ImageryConfig

    def setup(self):
        c = self.config
        self.cell = nn.OptimizedLSTMCell(c.hidden, name="lstm")
        self.head = nn.Dense(c.latent_dim * c.num_mixtures * 3, name="mdn")

    def __call__(self, carry, m, a):
        c = self.config
        x = jnp.concatenate([m, jax.nn.one_hot(a, c.num_actions, dtype=m.dtype)], axis=-1)
        carry, h = self.cell(carry, x)
        return carry, self.head(h)


@dataclasses.dataclass(frozen=True)
class ImageryModel(C.PureModel):
    """The MDN-RNN as pure functions over an explicit parameter pytree. carry = (c, h) of the LSTM."""

    config: ImageryConfig = ImageryConfig()

    @property
    def module(self) -> _ImageryModule:
        return _ImageryModule(self.config)

    def initial_carry(self, batch_shape: tuple[int, ...] = ()):
        z = jnp.zeros(tuple(batch_shape) + (self.config.hidden,), jnp.float32)
        return (z, z)

    def _init_params(self, key):
        c = self.config
        return self.module.init(key, self.initial_carry((1,)), jnp.zeros((1, c.latent_dim), jnp.float32),
                                jnp.zeros((1,), jnp.int32))["params"]

    @staticmethod
    def hidden(carry):
        """h_t, the input MIND gives the planner: (..., hidden)."""
        return carry[1]

    def step(self, params, carry, m_t, a_t):
        """(carry, Mixture over m_{t+k}) from the code m_t (..., latent_dim) and action ids a_t (...,)."""
        c = self.config
        C.check_last_dim("ImageryModel.step", "m_t", m_t, c.latent_dim, "ImageryConfig.latent_dim")
        carry, raw = self.module.apply({"params": params}, carry, jnp.asarray(m_t, jnp.float32), jnp.asarray(a_t, jnp.int32))
        return carry, mixture_from_raw(raw, c.latent_dim, c.num_mixtures, c.min_scale)

    def observe(self, params, carry, ms, actions, steps=None):
        """Scan `step` over time-major sequences ms (T, ..., latent_dim), actions (T, ...):
        (final carry, Mixture with fields (T, ..., latent_dim, num_mixtures)). With `steps`
        (T, ...) bool, the carry moves on only where it is True (the planner's steps, for
        `stepping="planner"`) and is held elsewhere; the mixture is computed at every step."""
        if steps is None:
            return jax.lax.scan(lambda carry, x: self.step(params, carry, *x), carry, (ms, actions))

        def body(carry, x):
            m, a, s = x
            new, mix = self.step(params, carry, m, a)
            return C.where_tree(s, new, carry), mix

        return jax.lax.scan(body, carry, (ms, actions, jnp.asarray(steps, bool)))

    def loss(self, params, ms, actions, targets, mask=None, steps=None):
        """Mean negative log-likelihood per latent dimension of `targets` (T, B, latent_dim) given
        (ms, actions) from a zero carry; `mask` (T, B) weights the steps (padding = False); `steps`
        as in `observe`."""
        carry = self.initial_carry(ms.shape[1:-1])
        _, mix = self.observe(params, carry, ms, actions, steps)
        nll = -log_prob(mix, targets) / self.config.latent_dim
        if mask is None:
            return jnp.mean(nll)
        w = jnp.asarray(mask, jnp.float32)
        return jnp.sum(nll * w) / jnp.maximum(jnp.sum(w), 1.0)
