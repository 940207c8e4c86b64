"""The paper's rewards r_f, r_p, r_m on hand-made cases, the ablation switches, RewardConfig validation."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mindjax.train.rewards import (
    RewardConfig, answer_probability, final_reward, planned_reward, progressive_reward,
)


def np_softmax(x):
    e = np.exp(x - x.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


@pytest.mark.parametrize("n", [0, 1, 37, 79, 80])
def test_correct_answer_after_n_actions(n):
    cfg = RewardConfig(lambda_f=0.25, n_max=80)
    assert float(final_reward(True, n, cfg)) == 1.0 + 0.25 * (80 - n)


def test_final_reward_cases():
    cfg = RewardConfig(lambda_f=0.5, n_max=10)
    r = final_reward(jnp.array([True, True, False, False]), jnp.array([4, 15, 4, 0]), cfg)
    # past N_max the bonus is clipped at 0 (max(N_max - n, 0)); a wrong answer gives 0
    np.testing.assert_array_equal(r, [1.0 + 0.5 * 6, 1.0, 0.0, 0.0])
    assert r.dtype == jnp.float32
    assert float(final_reward(True, 3, RewardConfig(lambda_f=0.0))) == 1.0
    assert float(final_reward(True, 3, dataclasses.replace(cfg, use_final=False))) == 0.0


def test_progressive_reward():
    r = progressive_reward(jnp.array([3.0, 2.0, 1.5]), jnp.array([2.75, 2.25, 1.5]))
    np.testing.assert_allclose(r, [0.25, -0.25, 0.0])
    # along a path the terms telescope to d_0 - d_T
    d = jnp.array([5.0, 4.5, 4.75, 3.0, 1.0])
    assert float(jnp.sum(progressive_reward(d[:-1], d[1:]))) == pytest.approx(4.0)
    off = progressive_reward(d[:-1], d[1:], RewardConfig(use_progressive=False))
    np.testing.assert_array_equal(off, np.zeros(4))


def test_planned_reward_is_softmax_difference():
    rng = np.random.default_rng(0)
    lm = rng.normal(size=(3, 4, 172)).astype(np.float32)
    lf = rng.normal(size=(3, 4, 172)).astype(np.float32)
    ans = rng.integers(0, 172, size=(3, 4))
    got = jax.jit(planned_reward)(lm, lf, ans)
    pm, pf = np_softmax(lm.astype(np.float64)), np_softmax(lf.astype(np.float64))
    want = np.take_along_axis(pm, ans[..., None], -1)[..., 0] - np.take_along_axis(pf, ans[..., None], -1)[..., 0]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(answer_probability(lm, ans), np.take_along_axis(pm, ans[..., None], -1)[..., 0],
                               rtol=1e-5)


def test_planned_reward_hand_case():
    # logits log([0.5, 0.25, 0.25]) vs log([0.2, 0.4, 0.4]): the mental image raised P(o*=0) by 0.3
    lm = jnp.log(jnp.array([0.5, 0.25, 0.25]))
    lf = jnp.log(jnp.array([0.2, 0.4, 0.4]))
    assert float(planned_reward(lm, lf, 0)) == pytest.approx(0.3, abs=1e-6)
    assert float(planned_reward(lm, lf, 1)) == pytest.approx(-0.15, abs=1e-6)
    assert float(planned_reward(lm, lf, 0, RewardConfig(use_planned=False))) == 0.0
    with pytest.raises(ValueError, match="one shape"):
        planned_reward(jnp.zeros((2, 3)), jnp.zeros((2, 4)), jnp.zeros(2, jnp.int32))


def test_ablation_switches():
    cfg = RewardConfig()
    assert cfg.use_final and cfg.use_progressive and cfg.use_planned
    assert cfg.n_max == 80  # the paper's N_max
    ab = cfg.without("r_p", "r_m")
    assert (ab.use_final, ab.use_progressive, ab.use_planned) == (True, False, False)
    with pytest.raises(ValueError, match="r_x"):
        cfg.without("r_x")
    # switched-off terms keep the batch shape
    assert planned_reward(jnp.zeros((5, 3)), jnp.zeros((5, 3)), jnp.zeros(5, jnp.int32), ab).shape == (5,)
    assert progressive_reward(jnp.zeros(5), jnp.zeros(5), ab).shape == (5,)
    assert final_reward(jnp.ones(5, bool), 3, cfg.without("r_f")).shape == (5,)


def test_traced_switches_give_the_constant_switches_terms():
    # what the RL updates do: the switches are inputs of one compiled program
    cfg = RewardConfig(lambda_f=0.5, n_max=10)
    correct, n = jnp.array([True, False, True]), jnp.array([4, 2, 12])
    before, after = jnp.array([3.0, 2.0, 1.0]), jnp.array([2.75, 2.25, 1.0])
    lm, lf, ans = jnp.array([[2.0, 0.0], [0.0, 1.0], [1.0, 1.0]]), jnp.zeros((3, 2)), jnp.array([0, 0, 1])

    def terms(c):
        return final_reward(correct, n, c), progressive_reward(before, after, c), planned_reward(lm, lf, ans, c)

    traced = jax.jit(lambda sw: terms(cfg.with_switches(sw)))
    for off in [(), ("r_f",), ("r_p",), ("r_m",), ("r_p", "r_m"), ("r_f", "r_p", "r_m")]:
        const = cfg.without(*off)
        for got, want in zip(traced(const.switches()), terms(const)):
            np.testing.assert_array_equal(got, want)
            assert got.dtype == want.dtype == jnp.float32
        assert all(bool(jnp.all(t == 0)) for t, name in zip(terms(const), ("r_f", "r_p", "r_m")) if name in off)
    assert traced._cache_size() == 1
    with pytest.raises(ValueError, match="use_planned"):
        cfg.with_switches({"use_final": True, "use_progressive": True})


@pytest.mark.parametrize("field,value", [
    ("lambda_f", -0.1), ("lambda_f", float("nan")), ("lambda_f", True),
    ("n_max", 0), ("n_max", 2.5), ("use_final", 1), ("use_planned", "yes"), ("use_progressive", None),
])
def test_config_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=rf"RewardConfig\.{field}"):
        RewardConfig(**{field: value})


def test_config_is_frozen_and_hashable():
    cfg = RewardConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.lambda_f = 1.0
    assert hash(cfg) == hash(RewardConfig())
