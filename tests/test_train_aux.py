"""The navigator's auxiliary heads (NavigatorConfig.aux_heads, mindjax.train.aux_objectives):
their parameters exist only when named and leave the policy as it is, their targets against a
NumPy reference, their losses fitted from the planner's state on a fixed batch, and a checkpoint
with heads refused by a config without them (and the reverse), naming the field.
(That bc's loss reaches every parameter, the heads' included: tests/test_train_gradients.py.)"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import train_helpers as th
from mindjax.actions import FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from mindjax.models import Navigator, NavigatorConfig
from mindjax.train import bc
from mindjax.train.agent import Agent
from mindjax.train.aux_objectives import PROGRESS_SCALE, STOP_NEAR, segment_targets
from mindjax.train.batches import BatchSampler
from mindjax.train.bc import BCStageConfig
from mindjax.train.checkpoint import CheckpointConfigError
from mindjax.train.dagger import DAggerStageConfig
from mindjax.train.loop import build_stage, camera_for, run_stage
from mindjax.train.restore import load_stage_params
from mindjax.train.stage import StageContext

HEADS = ("progress", "stop_near")
WITH_HEADS = {"agent.navigator.aux_heads": list(HEADS)}  # as a --config file gives it
SMALL = dict(image_dim=16, question_dim=8, mind_dim=12, hidden=24, input_dim=24, action_embed_dim=4, controller_hidden=16)


def test_bad_heads_and_weights_name_the_field():
    for heads in (("nope",), ("progress", "progress"), ("stop_near", "progress"), ["progress"], "progress"):
        with pytest.raises(ValueError, match=r"NavigatorConfig\.aux_heads"):
            NavigatorConfig(aux_heads=heads)
    for cls in (BCStageConfig, DAggerStageConfig):
        with pytest.raises(ValueError, match=rf"{cls.__name__}\.aux_weight"):
            cls(aux_weight=-0.5)
        assert cls(aux_weight=0.0).aux_weight == 0.0


def test_heads_exist_only_when_named_and_leave_the_policy_as_it_is():
    plain = Navigator(NavigatorConfig(**SMALL))
    heads = Navigator(NavigatorConfig(**SMALL, aux_heads=HEADS))
    p0, p1 = plain.init(jax.random.key(0)), heads.init(jax.random.key(0))
    assert set(p1) - set(p0) == {"aux_progress", "aux_stop_near"}
    assert p1["aux_progress"]["kernel"].shape == (24, 1)
    assert plain.aux_predictions(p0, jnp.zeros((2, 24))) == {}
    # the policy reads no head: the same shared parameters give the same step
    shared = {k: v for k, v in p1.items() if k in p0}
    k1, k2 = jax.random.split(jax.random.key(1))
    feats, q, mind = jax.random.normal(k1, (3, 16)), jax.random.normal(k2, (3, 8)), jnp.ones((3, 12))
    outs = [jax.jit(lambda p, n=n: n.policy_step(p, jax.random.key(2), n.initial_carry((3,)), feats, q, mind))(p)
            for n, p in ((plain, shared), (heads, p1))]
    for a, b in zip(jax.tree.leaves(outs[0]), jax.tree.leaves(outs[1])):
        np.testing.assert_array_equal(a, b)


def _reference_targets(actions, n, start, window):
    """NumPy, step by step: the forwards' last index read off the path, then each step's counts."""
    out = {"progress": np.zeros((window, len(n))), "stop_near": np.zeros((window, len(n)))}
    for b in range(len(n)):
        path = list(actions[b][:n[b]])
        last_forward = max((i for i, a in enumerate(path) if a == FORWARD), default=-1)
        for i in range(window):
            pose = start[b] + i
            out["progress"][i, b] = max(last_forward + 1 - pose, 0) / PROGRESS_SCALE
            out["stop_near"][i, b] = float(len(path) - pose <= STOP_NEAR)  # the stop is among the next 5
    return out


def test_targets_on_a_hand_made_segment():
    F, L, R, S, P = FORWARD, TURN_LEFT, TURN_RIGHT, STOP, -1
    actions = np.array([[F, F, L, F, F, F, R, R, S, P, P, P],
                        [L, L, S, P, P, P, P, P, P, P, P, P],   # no forward: arrived at the start
                        [F, F, F, F, F, F, F, F, F, F, F, S]], np.int32)
    n = np.array([9, 3, 12], np.int32)
    start = np.array([2, 0, 1], np.int32)
    got = jax.device_get(segment_targets(HEADS, jnp.asarray(actions), jnp.asarray(n), jnp.asarray(start), 8))
    want = _reference_targets(actions, n, start, 8)
    np.testing.assert_allclose(got["progress"], want["progress"], rtol=1e-6)
    np.testing.assert_array_equal(got["stop_near"], want["stop_near"])
    # spelled out for the first path: 4 actions left to the arrival at pose 2, then 3, 2, 1, 0 ...
    np.testing.assert_allclose(got["progress"][:, 0] * PROGRESS_SCALE, [4, 3, 2, 1, 0, 0, 0, 0], atol=1e-5)
    np.testing.assert_array_equal(got["stop_near"][:, 0], [0, 0, 1, 1, 1, 1, 1, 1])  # the stop at pose 8
    assert segment_targets((), jnp.asarray(actions), jnp.asarray(n), jnp.asarray(start), 8) == {}


def test_bc_segments_carry_their_targets(ds):
    """bc.prepare's targets are those of each segment's own start (read off its mask: the segment
    runs to the stop), on a real batch, recovery rows among them."""
    cfg = th.run_config("blindfold", **WITH_HEADS)  # no frames to render
    agent = Agent(cfg.agent)
    ctx = StageContext(agent, dataclasses.replace(cfg.bc, window=12, cache=False), camera_for(cfg.agent))
    params = agent.init(jax.random.key(0), ("question", "navigator"))
    batch = BatchSampler(ds, 8, 0, recovery=0.5).batch_at(0)
    extra = bc.init_extra(ctx, params)._replace(level=jnp.int32(12))
    data = jax.device_get(jax.jit(lambda b, k: bc.prepare(ctx, params, extra, b, k))(batch, jax.random.key(3)))
    b = jax.device_get(batch.questions)
    n = b.action_mask.sum(1)
    start = n - np.asarray(data.mask).sum(0)
    want = _reference_targets(b.actions, n, start, 12)
    mask = np.asarray(data.mask)
    assert mask.any()
    for h in HEADS:
        np.testing.assert_allclose(np.asarray(data.aux_targets[h])[mask], want[h][mask], rtol=1e-6)


def test_aux_losses_fall_below_what_a_constant_reaches_on_a_fixed_batch(ds, mind_run, tmp_path):
    # One batch, the update's randomness fixed (state.step reset before each): the heads read the
    # planner state, so they fit the batch beyond any constant guess: R^2 of progress well above
    # 0 (a head reading nothing stays at or below 0; measured: -0.4 to 0.6 over the 40 updates), and the stop's cross-entropy well below the
    # entropy of its base rate (the best a constant logit reaches).
    cfg = th.run_config("mind", **WITH_HEADS)
    with build_stage("bc", ds, str(tmp_path / "run"), cfg, init_from=mind_run) as built:
        state, dp = built.state, built.dp
        batch = dp.shard(built.batches.batch_at(0))
        ms = []
        for _ in range(40):
            state, terms, m = built.update(state.replace(step=dp.replicate(jnp.int32(0))), built.frozen, batch)
            ms.append(jax.device_get({**terms, **m}))
    r2 = [float(m["aux_progress_r2"]) for m in ms]
    bce = [float(m["aux_stop_near_bce"]) for m in ms]
    p = float(ms[0]["aux_stop_near_rate"])
    floor = -(p * math.log(p) + (1 - p) * math.log(1 - p))
    assert 0 < p < 1 and all(math.isfinite(v) for v in r2 + bce)
    assert r2[0] < 0.1 and r2[-1] > 0.3, np.round(r2, 3).tolist()
    assert bce[-1] < 0.8 * floor, (floor, np.round(bce, 3).tolist())


def test_a_checkpoint_with_heads_and_a_config_without_are_refused_naming_the_field(tiny, mind_run, tmp_path):
    run = str(tmp_path / "heads")
    heads, plain = th.run_config("mind", **WITH_HEADS), th.run_config("mind")
    run_stage("bc", tiny, run, heads, steps=1, quiet=True, init_from=mind_run)
    camera = camera_for(plain.agent)
    got = load_stage_params([run], "bc", heads, camera, ("navigator",))["navigator"]
    assert {"aux_progress", "aux_stop_near"} <= set(got)
    # bc's navigator with heads, read by a stage or evaluation configured without them
    with pytest.raises(CheckpointConfigError, match=r"agent\.navigator\.aux_heads") as err:
        load_stage_params([run], "bc", plain, camera, ("navigator",))
    assert err.value.fields == ["agent.navigator.aux_heads"]
    # and the reverse: the fixture's bc, without heads, read under a config with them
    with pytest.raises(CheckpointConfigError, match=r"agent\.navigator\.aux_heads") as err:
        load_stage_params([mind_run], "bc", heads, camera, ("navigator",))
    assert err.value.fields == ["agent.navigator.aux_heads"]
    # the run folder itself refuses another bc without them
    with pytest.raises(CheckpointConfigError, match=r"agent\.navigator\.aux_heads"):
        run_stage("bc", tiny, run, plain, steps=1, quiet=True, init_from=mind_run)


def test_dagger_s_bc_term_carries_the_heads(tiny, mind_run, tmp_path):
    # dagger starts from a bc with heads and adds their losses to its bc term: traced, not compiled
    heads = th.run_config("mind", **WITH_HEADS)
    bc_run = str(tmp_path / "bc")
    run_stage("bc", tiny, bc_run, heads, steps=1, quiet=True, init_from=mind_run)
    with build_stage("dagger", tiny, str(tmp_path / "dagger"), heads, init_from=bc_run) as built:
        batch = built.dp.shard(built.batches.batch_at(0))
        _, terms, metrics = jax.eval_shape(built.update, built.state, built.frozen, batch)
    assert {"bc_aux_progress_mse", "bc_aux_stop_near_bce", "bc_aux_progress_r2"} <= set(metrics)
    assert "bc_loss" in terms
