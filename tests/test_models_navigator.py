"""The PACMAN navigator (mindjax.models.navigator): planner/controller shapes for LSTM and GRU,
MIND vs PACMAN inputs, a whole rollout as one lax.scan (jit, vmap), finite gradients, the
controller's 5-repeat limit, and the clear error of a planner fed NaN features outside jit."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mindjax.models import PACMAN, Navigator, NavigatorConfig, pacman_config

SMALL = dict(image_dim=16, question_dim=8, mind_dim=12, hidden=24, input_dim=24, action_embed_dim=4, controller_hidden=16)
B, T = 3, 16


def _rollout_fn(nav, greedy=False):
    def run(params, key, feats, q, mind):
        def body(carry, x):
            k, f, m = x
            carry, out = nav.policy_step(params, k, carry, f, q, m if nav.config.use_mind else None, greedy=greedy)
            return carry, out

        keys = jax.random.split(key, feats.shape[0])
        return jax.lax.scan(body, nav.initial_carry(feats.shape[1:-1]), (keys, feats, mind))

    return jax.jit(run)


@pytest.fixture(scope="module")
def setup():
    nav = Navigator(NavigatorConfig(**SMALL))
    params = nav.init(jax.random.key(0))
    k1, k2, k3 = jax.random.split(jax.random.key(1), 3)
    feats = jax.random.normal(k1, (T, B, 16))
    q = jax.random.normal(k2, (B, 8))
    mind = jax.random.normal(k3, (T, B, 12))
    return nav, params, feats, q, mind, _rollout_fn(nav)


def _with_controller_bias(params, bias):
    p = jax.tree.map(lambda x: x, params)
    p["controller_out"] = {"kernel": jnp.zeros_like(params["controller_out"]["kernel"]), "bias": jnp.asarray(bias, jnp.float32)}
    return p


def _no_stop(params):
    p = jax.tree.map(lambda x: x, params)
    p["policy"] = dict(params["policy"], bias=params["policy"]["bias"].at[3].set(-1e4))
    return p


@pytest.mark.parametrize("rnn", ["lstm", "gru"])
def test_planner_and_controller_shapes(rnn):
    nav = Navigator(NavigatorConfig(rnn=rnn, **SMALL))
    params = nav.init(jax.random.key(0))
    carry = nav.initial_planner_carry((B,))
    carry, logits, value = nav.planner_step(params, carry, jnp.ones((B, 16)), jnp.ones((B, 8)),
                                            jnp.full((B,), nav.config.start_action), jnp.ones((B, 12)))
    assert logits.shape == (B, 4) and value.shape == (B,) and logits.dtype == jnp.float32
    h = nav.planner_hidden(carry)
    assert h.shape == (B, 24)
    assert ("planner_lstm" if rnn == "lstm" else "planner_gru") in params
    c = nav.controller_step(params, h, jnp.ones((B, 16)), jnp.argmax(logits, -1))
    assert c.shape == (B, 2)


def test_default_config_sizes():
    nav = Navigator()
    params = jax.eval_shape(nav.init, jax.random.key(0))  # shapes only, nothing compiled
    # image 128 + question 128 + action 32 + MIND 512
    assert params["planner_in"]["kernel"].shape == (128 + 128 + 32 + 512, 256)
    pac = PACMAN()
    assert pac.config.use_mind is False and pac.config == pacman_config()
    assert jax.eval_shape(pac.init, jax.random.key(0))["planner_in"]["kernel"].shape == (128 + 128 + 32, 256)


def test_pacman_ignores_mind_and_mind_needs_it(setup):
    nav, params, feats, q, mind, _ = setup
    with pytest.raises(ValueError, match="use_mind"):
        nav.planner_step(params, nav.initial_planner_carry((B,)), feats[0], q, jnp.zeros((B,), jnp.int32))
    pac = PACMAN(**SMALL)
    pp = pac.init(jax.random.key(0))
    c = pac.initial_planner_carry((B,))
    _, l1, _ = pac.planner_step(pp, c, feats[0], q, jnp.zeros((B,), jnp.int32))
    _, l2, _ = pac.planner_step(pp, c, feats[0], q, jnp.zeros((B,), jnp.int32), mind=mind[0])
    np.testing.assert_array_equal(l1, l2)


def test_rollout_scan_bookkeeping(setup):
    nav, params, feats, q, mind, run = setup
    carry, out = run(params, jax.random.key(2), feats, q, mind)
    assert out.action.shape == (T, B) and out.action.dtype == jnp.int32
    assert bool(jnp.all((out.action >= 0) & (out.action < 4)))
    assert bool(jnp.all(out.planned[0])) and bool(jnp.all(out.forced[0]))
    a, planned = np.asarray(out.action), np.asarray(out.planned)
    # between planner steps the action is held; log-probs are 0 where nothing was decided
    for t in range(1, T):
        held = ~planned[t]
        np.testing.assert_array_equal(a[t][held], a[t - 1][held])
    assert np.all(np.asarray(out.planner_log_prob)[~planned] == 0)
    assert np.all(np.asarray(out.controller_log_prob)[np.asarray(out.forced)] == 0)
    assert bool(jnp.all(jnp.isfinite(out.value)))
    # vmap over a batch of episodes gives the same as the batched call (greedy: no key dependence)
    g = _rollout_fn(nav, greedy=True)
    _, og = g(params, jax.random.key(2), feats, q, mind)
    ov = jax.vmap(lambda f, qq, m: g(params, jax.random.key(2), f[:, None], qq[None], m[:, None])[1].action[:, 0],
                  in_axes=(1, 0, 1))(feats, q, mind)
    np.testing.assert_array_equal(np.asarray(ov).T, og.action)


@pytest.mark.parametrize("max_repeats", [5, 2])
def test_controller_repeat_limit(setup, max_repeats):
    nav0, params, feats, q, mind, _ = setup
    nav = Navigator(NavigatorConfig(max_repeats=max_repeats, **SMALL))
    run = _rollout_fn(nav)
    # a controller that always says "continue": control still returns every max_repeats actions
    p = _no_stop(_with_controller_bias(params, [-1e4, 1e4]))
    _, out = run(p, jax.random.key(3), feats, q, mind)
    planned = np.asarray(out.planned)
    expect = (np.arange(T) % max_repeats) == 0
    np.testing.assert_array_equal(planned, np.broadcast_to(expect[:, None], (T, B)))
    assert np.all(np.asarray(out.forced)[expect]) and not np.any(np.asarray(out.forced)[~expect])
    assert np.all(np.asarray(out.controller_continue)[~expect])
    # a controller that always returns control: the planner decides every step
    _, out = run(_no_stop(_with_controller_bias(params, [1e4, -1e4])), jax.random.key(3), feats, q, mind)
    assert bool(jnp.all(out.planned))


def test_run_lengths_never_exceed_limit(setup):
    nav, params, feats, q, mind, run = setup
    p = _no_stop(_with_controller_bias(params, [-1.0, 1.5]))  # mostly continue, sometimes return
    _, out = run(p, jax.random.key(9), jnp.tile(feats, (3, 1, 1)), q, jnp.tile(mind, (3, 1, 1)))
    planned = np.asarray(out.planned)
    for b in range(B):
        starts = np.flatnonzero(planned[:, b])
        runs = np.diff(np.append(starts, planned.shape[0]))
        assert runs.max() <= 5 and runs.min() >= 1


def test_after_stop_the_planner_decides(setup):
    nav, params, feats, q, mind, run = setup
    p = jax.tree.map(lambda x: x, params)
    p["policy"] = dict(params["policy"], bias=jnp.array([-1e4, -1e4, -1e4, 1e4]))
    _, out = run(_with_controller_bias(p, [-1e4, 1e4]), jax.random.key(3), feats, q, mind)
    assert bool(jnp.all(out.action == 3)) and bool(jnp.all(out.planned)) and bool(jnp.all(out.forced))


def test_gradients_finite(setup):
    nav, params, feats, q, mind, _ = setup

    def loss(p):
        carry = nav.initial_planner_carry((B,))
        prev = jnp.full((B,), nav.config.start_action)
        total = 0.0
        for t in range(3):
            carry, logits, value = nav.planner_step(p, carry, feats[t], q, prev, mind[t])
            prev = jnp.argmax(logits, -1)
            c = nav.controller_step(p, nav.planner_hidden(carry), feats[t], prev)
            total = total + jnp.sum(jax.nn.log_softmax(logits)[:, 0]) + jnp.sum(value ** 2) + jnp.sum(c)
        return total

    g = jax.jit(jax.grad(loss))(params)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(g))
    assert float(jnp.abs(g["controller_out"]["kernel"]).max()) > 0 and float(jnp.abs(g["planner_in"]["kernel"]).max()) > 0


def test_nan_features_raise_outside_jit(setup):
    nav, params, feats, q, mind, _ = setup
    bad = feats[0].at[1, 3].set(jnp.nan)
    carry = nav.initial_planner_carry((B,))
    prev = jnp.zeros((B,), jnp.int32)
    with pytest.raises(ValueError, match=r"Navigator.planner_step: input 'image' holds 1 non-finite"):
        nav.planner_step(params, carry, bad, q, prev, mind[0])
    with pytest.raises(ValueError, match="'mind'"):
        nav.planner_step(params, carry, feats[0], q, prev, mind[0].at[0, 0].set(jnp.inf))
    with pytest.raises(ValueError, match="'question'"):
        nav.policy_step(params, jax.random.key(0), nav.initial_carry((B,)), feats[0], q.at[0, 0].set(jnp.nan), mind[0])
    with pytest.raises(ValueError, match="Navigator.controller_step"):
        nav.controller_step(params, nav.planner_hidden(carry), bad, prev)
    # under jit there is no check: NaN flows through
    _, logits, _ = jax.jit(nav.planner_step)(params, carry, bad, q, prev, mind[0])
    assert bool(jnp.any(jnp.isnan(logits)))


def test_config_validation():
    with pytest.raises(ValueError, match="NavigatorConfig.rnn"):
        NavigatorConfig(rnn="transformer")
    with pytest.raises(ValueError, match="NavigatorConfig.max_repeats"):
        NavigatorConfig(max_repeats=0)
    with pytest.raises(ValueError, match="NavigatorConfig.num_actions"):
        NavigatorConfig(num_actions=5)
    with pytest.raises(ValueError, match="NavigatorConfig.use_mind"):
        NavigatorConfig(use_mind=1)
    with pytest.raises(ValueError, match="image_dim"):
        nav = Navigator(NavigatorConfig(**SMALL))
        nav.planner_step(None, nav.initial_planner_carry((1,)), jnp.zeros((1, 5)), jnp.zeros((1, 8)), jnp.zeros((1,), jnp.int32), jnp.zeros((1, 12)))


@pytest.mark.parametrize("max_repeats", [5, 2])
def test_expert_planner_steps_are_the_teacher_forced_rule(setup, max_repeats):
    """`expert_planner_steps` (no networks) gives the planner steps that `policy_step`, teacher-forced
    with an expert's actions and no `planned`, takes, and both match the rule in words (NumPy)."""
    from model_helpers import expert_plan_reference
    from mindjax.models.navigator import expert_planner_steps

    nav, params, feats, q, mind, _ = setup
    nav = Navigator(NavigatorConfig(**{**SMALL, "max_repeats": max_repeats}))
    rng = np.random.default_rng(max_repeats)
    runs = [(int(rng.integers(0, 3)), int(rng.integers(1, 9))) for _ in range(6)]  # runs longer than the cap too
    seq = np.concatenate([np.full(n, a) for a, n in runs] + [[3]])[:T]
    acts = np.stack([seq, np.roll(seq, 3), np.r_[seq[:5], 3, seq[6:]]], 1).astype(np.int32)  # (T, B), a mid stop
    got = np.asarray(jax.jit(expert_planner_steps, static_argnums=1)(jnp.asarray(acts), max_repeats))

    def body(carry, x):
        f, m, a = x
        return nav.policy_step(params, None, carry, f, q, m, action=a)

    _, out = jax.lax.scan(body, nav.initial_carry((B,)), (feats, mind, jnp.asarray(acts)))
    np.testing.assert_array_equal(got, np.asarray(out.planned))
    np.testing.assert_array_equal(got, expert_plan_reference(acts, max_repeats)[0])
    assert (~got).any() and got[1:].any()
