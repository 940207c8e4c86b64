"""GAE, TD errors, discounted returns and the REINFORCE baseline against plain NumPy loops."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mindjax.train.advantage import MovingAverageBaseline, discounted_returns, gae


# ----------------------------------------------------------------------------- NumPy references

def ref_gae(r, v, last, term, trunc, gamma, lam, nv=None):
    """Per column, a plain loop: done-masked, bootstrapped on truncation and at the rollout's end."""
    T = r.shape[0]
    adv = np.zeros_like(r, dtype=np.float64)
    for b in np.ndindex(r.shape[1:]):
        nxt = 0.0
        for t in reversed(range(T)):
            if nv is not None:
                next_v = nv[(t,) + b]
            else:
                next_v = v[(t + 1,) + b] if t + 1 < T else last[b]
            delta = r[(t,) + b] + (0.0 if term[(t,) + b] else gamma * next_v) - v[(t,) + b]
            if term[(t,) + b] or trunc[(t,) + b]:
                nxt = 0.0
            adv[(t,) + b] = delta + gamma * lam * nxt
            nxt = adv[(t,) + b]
    return adv


def ref_returns(r, last, term, trunc, gamma, nv):
    """Forward sums: G_t = sum_k gamma^k r_{t+k} up to the episode's end, plus the bootstrap there."""
    T = r.shape[0]
    out = np.zeros_like(r, dtype=np.float64)
    for b in np.ndindex(r.shape[1:]):
        for t in range(T):
            g, k = 0.0, 0
            while True:
                s = t + k
                g += gamma ** k * r[(s,) + b]
                if term[(s,) + b]:
                    break
                if trunc[(s,) + b]:
                    g += gamma ** (k + 1) * nv[(s,) + b]
                    break
                if s == T - 1:  # the rollout's end: V(s_T), which next_values[-1] gives when present
                    g += gamma ** (k + 1) * (last[b] if nv is None else nv[(s,) + b])
                    break
                k += 1
            out[(t,) + b] = g
    return out


_gae = jax.jit(lambda r, v, l, te, tr, g, lam, nv: gae(r, v, l, te, tr, gamma=g, lam=lam, next_values=nv))
_gae_default = jax.jit(lambda r, v, l, te, tr, g, lam: gae(r, v, l, te, tr, gamma=g, lam=lam))
_ret = jax.jit(lambda r, te, tr, l, g, nv: discounted_returns(r, te, tr, l, gamma=g, next_values=nv))


@st.composite
def rollouts(draw):
    T = draw(st.sampled_from([1, 4, 13]))
    B = draw(st.sampled_from([1, 3]))
    seed = draw(st.integers(0, 2**31 - 1))
    p_term = draw(st.sampled_from([0.0, 0.15, 0.5]))
    p_trunc = draw(st.sampled_from([0.0, 0.15]))
    rng = np.random.default_rng(seed)
    r = rng.normal(size=(T, B)).astype(np.float32)
    v = rng.normal(size=(T, B)).astype(np.float32)
    nv = rng.normal(size=(T, B)).astype(np.float32)
    last = rng.normal(size=(B,)).astype(np.float32)
    term = rng.random((T, B)) < p_term
    trunc = (rng.random((T, B)) < p_trunc) & ~term
    gamma = draw(st.sampled_from([0.0, 0.5, 0.9, 0.99, 1.0]))
    lam = draw(st.sampled_from([0.0, 0.5, 0.95, 1.0]))
    return r, v, nv, last, term, trunc, np.float32(gamma), np.float32(lam)


@settings(max_examples=40)
@given(rollouts())
def test_gae_equals_numpy_loop(data):
    r, v, nv, last, term, trunc, gamma, lam = data
    adv, ret = _gae_default(r, v, last, term, trunc, gamma, lam)
    want = ref_gae(r, v, last, term, trunc, float(gamma), float(lam))
    np.testing.assert_allclose(adv, want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, want + v, rtol=1e-5, atol=1e-5)
    # with explicit successor values (auto-reset envs)
    adv2, _ = _gae(r, v, last, term, trunc, gamma, lam, nv)
    np.testing.assert_allclose(adv2, ref_gae(r, v, last, term, trunc, float(gamma), float(lam), nv),
                               rtol=1e-5, atol=1e-5)


@settings(max_examples=30)
@given(rollouts())
def test_lambda_one_is_monte_carlo_minus_values(data):
    r, v, nv, last, term, trunc, gamma, _ = data
    # an auto-reset rollout: the successor differs from the next row's state only where an episode ended
    shifted = np.concatenate([v[1:], last[None]], axis=0)
    nv = np.where(term | trunc, nv, shifted)
    adv, ret = _gae(r, v, last, term, trunc, gamma, np.float32(1.0), nv)
    g = _ret(r, term, trunc, last, gamma, nv)
    np.testing.assert_allclose(g, ref_returns(r, last, term, trunc, float(gamma), nv), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(adv, np.asarray(g) - v, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, g, rtol=1e-5, atol=1e-5)


@settings(max_examples=20)
@given(rollouts())
def test_lambda_zero_is_td_errors(data):
    r, v, _, last, term, trunc, gamma, _ = data
    adv, _ = _gae_default(r, v, last, term, trunc, gamma, np.float32(0.0))
    # one-step TD errors in NumPy: r_t + gamma * (1 - terminated_t) * V(s_{t+1}) - V(s_t)
    nxt = np.concatenate([v[1:], last[None]], axis=0)
    td = r + gamma * (1.0 - term.astype(np.float32)) * nxt - v
    np.testing.assert_allclose(adv, td, rtol=1e-5, atol=1e-5)


def test_gamma_zero_is_reward_minus_value():
    rng = np.random.default_rng(0)
    r, v = rng.normal(size=(2, 6, 2)).astype(np.float32)
    adv, ret = gae(r, v, np.ones(2, np.float32), np.zeros((6, 2), bool), gamma=0.0, lam=0.7)
    np.testing.assert_allclose(adv, r - v, atol=1e-6)
    np.testing.assert_allclose(ret, r, atol=1e-6)


def test_truncation_bootstraps_termination_does_not():
    r = np.array([1.0], np.float32)
    v = np.array([2.0], np.float32)
    nv = np.array([10.0], np.float32)
    yes, no = np.array([True]), np.array([False])
    adv_trunc, _ = gae(r, v, np.float32(0), no, yes, gamma=0.5, lam=1.0, next_values=nv)
    adv_term, _ = gae(r, v, np.float32(0), yes, no, gamma=0.5, lam=1.0, next_values=nv)
    assert float(adv_trunc[0]) == pytest.approx(1.0 + 0.5 * 10.0 - 2.0)
    assert float(adv_term[0]) == pytest.approx(1.0 - 2.0)
    # the chain stops at an episode boundary: the advantage before a truncation ignores what follows
    r2 = np.array([1.0, 100.0], np.float32)
    v2 = np.array([0.0, 0.0], np.float32)
    nv2 = np.array([3.0, 0.0], np.float32)
    adv, _ = gae(r2, v2, np.float32(0), np.array([False, False]), np.array([True, False]),
                 gamma=1.0, lam=1.0, next_values=nv2)
    assert float(adv[0]) == pytest.approx(1.0 + 3.0)


def test_rollout_end_bootstraps_last_value():
    adv, ret = gae(np.zeros(3, np.float32), np.zeros(3, np.float32), np.float32(8.0),
                   np.zeros(3, bool), gamma=0.5, lam=1.0)
    np.testing.assert_allclose(ret, [1.0, 2.0, 4.0])


def test_batch_shape_and_vmap_agree():
    rng = np.random.default_rng(1)
    r, v = rng.normal(size=(2, 7, 2, 3)).astype(np.float32)
    last = rng.normal(size=(2, 3)).astype(np.float32)
    term = rng.random((7, 2, 3)) < 0.2
    adv, _ = gae(r, v, last, term, gamma=0.9, lam=0.8)
    col, _ = gae(r[:, 1, 2], v[:, 1, 2], last[1, 2], term[:, 1, 2], gamma=0.9, lam=0.8)
    np.testing.assert_allclose(adv[:, 1, 2], col, rtol=1e-6)
    vm = jax.vmap(lambda a, b, c, d: gae(a, b, c, d, gamma=0.9, lam=0.8).advantages, in_axes=(1, 1, 0, 1), out_axes=1)
    np.testing.assert_allclose(vm(r[:, :, 0], v[:, :, 0], last[:, 0], term[:, :, 0]), adv[:, :, 0], rtol=1e-6)


def test_shape_and_coefficient_errors_name_the_input():
    r = np.zeros((4, 2), np.float32)
    with pytest.raises(ValueError, match="terminated"):
        gae(r, r, np.zeros(2), np.zeros((4, 3), bool))
    with pytest.raises(ValueError, match="last_value"):
        gae(r, r, np.zeros(3), np.zeros((4, 2), bool))
    with pytest.raises(ValueError, match="lam"):
        gae(r, r, np.zeros(2), np.zeros((4, 2), bool), lam=1.5)


def test_moving_average_baseline():
    b = MovingAverageBaseline.create(decay=0.9)
    b = b.update(jnp.array([1.0, 3.0]))
    assert float(b.value) == pytest.approx(2.0)  # the first update takes the mean
    b = b.update(jnp.array([12.0, 0.0, 100.0]), mask=jnp.array([True, True, False]))
    assert float(b.value) == pytest.approx(0.9 * 2.0 + 0.1 * 6.0)
    assert int(b.count) == 2
    np.testing.assert_allclose(b.advantages(jnp.array([3.0])), [3.0 - 2.4], rtol=1e-6)
    # jit-able, and no gradient flows into the baseline
    b2 = jax.jit(lambda s, x: s.update(x))(b, jnp.ones(4))
    assert float(b2.value) == pytest.approx(0.9 * 2.4 + 0.1)
    g = jax.grad(lambda val: jnp.sum(b.replace(value=val).advantages(jnp.ones(2))))(b.value)
    assert float(g) == 0.0
    with pytest.raises(ValueError, match="decay"):
        MovingAverageBaseline.create(decay=1.0)
