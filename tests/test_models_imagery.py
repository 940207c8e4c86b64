"""The imagery model (mindjax.models.imagery): step/observe shapes under jit, vmap and scan; the
mixture log-likelihood against a SciPy reference; sampling statistics against the mixture's mean
and variance; the stability bounds (latents and logits up to +-1e4, scales down to 1e-6)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import log_softmax, logsumexp
from scipy.stats import norm

from mindjax.models import ImageryConfig, ImageryModel, Mixture, log_prob, mixture_from_raw, sample
from mindjax.models import imagery

SMALL = ImageryConfig(latent_dim=8, hidden=32, num_mixtures=5)


@pytest.fixture(scope="module")
def model():
    im = ImageryModel(SMALL)
    params = im.init(jax.random.key(0))
    return im, params


def _reference_log_prob(logits, mean, scale, m):
    """NumPy/SciPy: sum_d log sum_k pi_dk N(m_d; mu_dk, sigma_dk)."""
    lw = log_softmax(logits.astype(np.float64), axis=-1)
    comp = lw + norm.logpdf(m[..., None].astype(np.float64), mean.astype(np.float64), scale.astype(np.float64))
    return logsumexp(comp, axis=-1).sum(-1)


def test_default_sizes():
    im = ImageryModel()
    params = jax.eval_shape(im.init, jax.random.key(0))  # shapes only, nothing compiled
    carry, mix = jax.eval_shape(im.step, params, im.initial_carry((2,)), jnp.zeros((2, 128)), jnp.array([0, 3]))
    assert mix.logits.shape == mix.mean.shape == mix.scale.shape == (2, 128, 5)
    assert im.hidden(carry).shape == (2, 512) and im.hidden(carry).dtype == jnp.float32
    assert params["lstm"]["ii"]["kernel"].shape == (128 + 4, 512)


def test_step_jit_vmap_scan(model):
    im, params = model
    ms = jax.random.normal(jax.random.key(1), (6, 3, 8))
    acts = jax.random.randint(jax.random.key(2), (6, 3), 0, 4)
    carry0 = im.initial_carry((3,))
    carry, mix = jax.jit(im.observe)(params, carry0, ms, acts)
    assert mix.mean.shape == (6, 3, 8, 5) and im.hidden(carry).shape == (3, 32)
    # the same by hand, step by step, and under vmap over the batch
    c = carry0
    for t in range(6):
        c, mt = im.step(params, c, ms[t], acts[t])
        np.testing.assert_allclose(mt.mean, mix.mean[t], atol=1e-5)
    np.testing.assert_allclose(im.hidden(c), im.hidden(carry), atol=1e-5)
    step1 = jax.vmap(lambda c, m, a: im.step(params, c, m, a))
    _, mv = step1(carry0, ms[0], acts[0])
    np.testing.assert_allclose(mv.scale, mix.scale[0], atol=1e-5)
    assert bool(jnp.all(mix.scale > 0))


def test_loss_and_grad_finite(model):
    im, params = model
    ms = jax.random.normal(jax.random.key(1), (5, 2, 8))
    acts = jnp.zeros((5, 2), jnp.int32)
    mask = jnp.array([[True, True]] * 4 + [[True, False]])
    val, g = jax.jit(jax.value_and_grad(im.loss))(params, ms, acts, ms[::-1], mask)
    assert np.isfinite(float(val))
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(g))
    # large latents: still finite
    val, g = jax.jit(jax.value_and_grad(im.loss))(params, 1e4 * ms, acts, -1e4 * ms, mask)
    assert np.isfinite(float(val)) and all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(g))


_log_prob_jit = jax.jit(log_prob)


@settings(max_examples=20)
@given(st.integers(0, 2**31 - 1), st.sampled_from([(4, 5), (1, 1), (3, 2)]), st.floats(0.05, 5.0), st.floats(0.01, 1.0))
def test_log_prob_matches_scipy(seed, dk, spread, min_scale):
    d, k = dk
    rng = np.random.default_rng(seed)
    logits = rng.normal(0, 3, (2, d, k)).astype(np.float32)
    mean = rng.normal(0, spread, (2, d, k)).astype(np.float32)
    scale = rng.uniform(min_scale, 3.0, (2, d, k)).astype(np.float32)
    m = rng.normal(0, spread, (2, d)).astype(np.float32)
    got = np.asarray(_log_prob_jit(Mixture(jnp.asarray(logits), jnp.asarray(mean), jnp.asarray(scale)), jnp.asarray(m)))
    ref = _reference_log_prob(logits, mean, scale, m)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-3)


def test_raw_head_layout_and_elu_scale():
    raw = jnp.arange(2 * 3 * 3 * 5, dtype=jnp.float32).reshape(2, 3 * 3 * 5) / 10 - 3
    mix = mixture_from_raw(raw, 3, 5, 1e-6)
    r = np.asarray(raw).reshape(2, 3, 3, 5)
    np.testing.assert_allclose(mix.logits, r[:, :, 0])
    np.testing.assert_allclose(mix.mean, r[:, :, 1])
    x = r[:, :, 2]
    np.testing.assert_allclose(mix.scale, np.where(x > 0, x, np.expm1(x)) + 1 + 1e-6, rtol=1e-6)


_sample_jit = jax.jit(sample)


def test_sampling_statistics_match_mixture():
    rng = np.random.default_rng(3)
    d, k, n = 3, 5, 200_000
    mix1 = Mixture(jnp.asarray(rng.normal(0, 1, (d, k)), jnp.float32), jnp.asarray(rng.normal(0, 2, (d, k)), jnp.float32),
                   jnp.asarray(rng.uniform(0.2, 1.0, (d, k)), jnp.float32))
    mix = jax.tree.map(lambda x: jnp.broadcast_to(x, (n, d, k)), mix1)
    s = np.asarray(_sample_jit(jax.random.key(5), mix, 1.0))
    w = np.exp(log_softmax(np.asarray(mix1.logits, np.float64), -1))
    mu = (w * np.asarray(mix1.mean)).sum(-1)
    var = (w * (np.asarray(mix1.scale) ** 2 + np.asarray(mix1.mean) ** 2)).sum(-1) - mu**2
    np.testing.assert_allclose(imagery.mean(mix1), mu, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(imagery.variance(mix1), var, rtol=1e-4)
    np.testing.assert_allclose(s.mean(0), mu, atol=4 * np.sqrt(var / n).max() + 1e-3)
    np.testing.assert_allclose(s.var(0), var, rtol=0.03)
    # temperature: one component, variance scales with T
    one = Mixture(jnp.zeros((n, 1, 1)), jnp.full((n, 1, 1), 2.0), jnp.full((n, 1, 1), 1.5))
    s2 = np.asarray(_sample_jit(jax.random.key(6), one, 0.25))
    np.testing.assert_allclose(s2.mean(), 2.0, atol=0.01)
    np.testing.assert_allclose(s2.var(), 1.5**2 * 0.25, rtol=0.03)


def test_stability_bounds():
    """Latents, means and logits up to +-1e4 and scales down to 1e-6: loss and gradients finite."""
    d, k = 4, 5
    vals = jnp.array([-1e4, -1.0, 0.0, 1e4], jnp.float32)
    logits = jnp.stack([jnp.roll(vals, i) for i in range(k)], -1)  # (d, k) entries of +-1e4
    means = -logits
    # one compiled program for every case (op by op, each case would compile its own few hundred)
    value_and_grad = jax.jit(jax.value_and_grad(lambda r, m: log_prob(mixture_from_raw(r, d, k, 1e-6), m),
                                                argnums=(0, 1)))
    for scale_raw in (-1e4, 0.0, 1e4):
        raw = jnp.stack([logits, means, jnp.full((d, k), scale_raw)], -2).reshape(-1)
        for m in (vals, -vals, jnp.full((d,), 1e4), jnp.zeros(d)):
            val, (gr, gm) = value_and_grad(raw, m)
            assert np.isfinite(float(val)), (scale_raw, m)
            assert bool(jnp.all(jnp.isfinite(gr))) and bool(jnp.all(jnp.isfinite(gm))), (scale_raw, m)
    # a scale driven to the floor is 1e-6, never 0
    mix = mixture_from_raw(jnp.full((3 * d * k,), -1e4), d, k, 1e-6)
    np.testing.assert_allclose(mix.scale, 1e-6, rtol=1e-3)
    # scales exactly 1e-6 given directly, far-away latents
    mix = Mixture(jnp.zeros((d, k)), jnp.zeros((d, k)), jnp.full((d, k), 1e-6))
    val, g = jax.value_and_grad(lambda m: log_prob(mix, m))(jnp.full((d,), 1e4))
    assert np.isfinite(float(val)) and bool(jnp.all(jnp.isfinite(g)))
    # a sample from an extreme mixture is finite
    assert bool(jnp.all(jnp.isfinite(sample(jax.random.key(0), mixture_from_raw(raw, d, k, 1e-6), 1.0))))


def test_config_and_key_checks(model):
    im, params = model
    with pytest.raises(ValueError, match="ImageryConfig.num_mixtures"):
        ImageryConfig(num_mixtures=0)
    with pytest.raises(ValueError, match="ImageryConfig.min_scale"):
        ImageryConfig(min_scale=0.0)
    with pytest.raises(ValueError, match="latent_dim"):
        im.step(params, im.initial_carry((1,)), jnp.zeros((1, 9)), jnp.zeros((1,), jnp.int32))
    with pytest.raises(ValueError, match="temperature"):
        sample(jax.random.key(0), Mixture(jnp.zeros((1, 2)), jnp.zeros((1, 2)), jnp.ones((1, 2))), 0.0)
    with pytest.raises(TypeError, match="typed PRNG key"):
        sample(jax.random.PRNGKey(0), Mixture(jnp.zeros((1, 2)), jnp.zeros((1, 2)), jnp.ones((1, 2))))


def test_observe_with_steps_holds_the_carry_between_them(model):
    """`observe(steps=)` (planner stepping): the carry moves on only at the marked steps, so the
    mixtures there are those of observing the marked pairs alone, in order; elsewhere the step's
    mixture is computed from the held carry."""
    im, params = model
    ms = jax.random.normal(jax.random.key(5), (7, 2, 8))
    acts = jax.random.randint(jax.random.key(6), (7, 2), 0, 4)
    steps = np.array([[1, 1], [0, 1], [0, 0], [1, 0], [0, 1], [1, 1], [0, 0]], bool)
    carry, mix = jax.jit(im.observe)(params, im.initial_carry((2,)), ms, acts, jnp.asarray(steps))
    for b in range(2):
        idx = np.flatnonzero(steps[:, b])
        c1, alone = im.observe(params, im.initial_carry((1,)), ms[idx, b][:, None], acts[idx, b][:, None])
        np.testing.assert_allclose(mix.mean[idx, b], alone.mean[:, 0], atol=1e-5)
        np.testing.assert_allclose(im.hidden(carry)[b], im.hidden(c1)[0], atol=1e-5)
        # an unmarked step reads the carry after the marked steps before it
        t = int(np.flatnonzero(~steps[:, b])[-1])
        before = idx[idx < t]
        c2, _ = im.observe(params, im.initial_carry((1,)), ms[before, b][:, None], acts[before, b][:, None])
        _, m_t = im.step(params, c2, ms[t, b][None], acts[t, b][None])
        np.testing.assert_allclose(mix.mean[t, b], m_t.mean[0], atol=1e-5)
    # with every step marked it is the plain scan
    _, plain = im.observe(params, im.initial_carry((2,)), ms, acts)
    _, marked = im.observe(params, im.initial_carry((2,)), ms, acts, jnp.ones((7, 2), bool))
    np.testing.assert_allclose(plain.mean, marked.mean, atol=1e-6)
