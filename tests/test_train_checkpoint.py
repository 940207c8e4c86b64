"""Train state checkpoints (orbax), config refusal, the NaN/inf guard, params_sha256, run folders."""

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mindjax.train.checkpoint import (
    CheckpointConfigError, Checkpoints, NonFiniteLossError, TrainState, check_finite, params_sha256,
)
from mindjax.train.runs import RunDir


@dataclasses.dataclass(frozen=True)
class NetConfig:
    hidden: int = 8
    layers: tuple = (4, 4)


@dataclasses.dataclass(frozen=True)
class StageConfig:
    net: NetConfig = NetConfig()
    lr: float = 1e-4
    stage: str = "a2c"


OPT = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(1e-3))


def make_state(seed=0, hidden=8):
    k1, k2, k3 = jax.random.split(jax.random.key(seed), 3)
    params = {"enc": {"kernel": jax.random.normal(k1, (3, hidden)), "bias": jnp.zeros(hidden, jnp.bfloat16)},
              "head": {"kernel": jax.random.normal(k2, (hidden, 2))}}
    return TrainState.create(params, OPT, k3)


@jax.jit
def update(state):
    """One optimiser update on random gradients, so the optimiser state holds non-trivial moments."""
    key, sub = jax.random.split(state.key)
    grads = jax.tree_util.tree_map(lambda p: jax.random.normal(sub, p.shape).astype(p.dtype), state.params)
    updates, opt_state = OPT.update(grads, state.opt_state, state.params)
    return state.replace(params=optax.apply_updates(state.params, updates), opt_state=opt_state,
                         step=state.step + 1, key=key)


def advance(state, n=1):
    for _ in range(n):
        state = update(state)
    return state


def assert_bitwise_equal(a, b):
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for x, y in zip(la, lb):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            assert jax.random.key_impl(x) == jax.random.key_impl(y)
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape
        assert x.tobytes() == y.tobytes()


def test_save_restore_round_trip_is_bitwise(tmp_path):
    state = make_state()
    state = advance(state, 3)
    with Checkpoints(str(tmp_path / "ckpt"), StageConfig()) as ck:
        assert ck.save(state)
        template, _ = make_state(seed=1), None
        restored = ck.restore(template, 3)
    assert_bitwise_equal(restored, state)
    # the restored key continues the same random stream, and training continues identically
    np.testing.assert_array_equal(jax.random.uniform(restored.key, (4,)), jax.random.uniform(state.key, (4,)))
    assert_bitwise_equal(advance(restored, 2), advance(state, 2))


def test_restore_into_shapes_only_is_the_same_state(tmp_path):
    # what loading a finished stage restores into: jax.eval_shape's structs (no parameter drawn)
    state = advance(make_state(), 3)
    shapes = jax.eval_shape(lambda k: make_state(seed=1), jax.random.key(0)).replace(key=jax.random.key(5))
    assert isinstance(shapes.params["enc"]["kernel"], jax.ShapeDtypeStruct)
    with Checkpoints(str(tmp_path / "ckpt"), StageConfig()) as ck:
        ck.save(state)
        restored = ck.restore(shapes, 3)
    assert_bitwise_equal(restored, state)
    assert all(isinstance(x, jax.Array) for x in jax.tree.leaves(restored))


def test_a_stage_template_of_shapes_matches_a_fresh_state():
    from mindjax.train.agent import Agent
    from mindjax.train.config import load_config
    from mindjax.train.loop import camera_for
    from mindjax.train.registry import STAGE_DEFS
    from mindjax.train.restore import abstract_state, template_state
    from mindjax.train.stage import StageContext

    cfg = load_config("mind", overrides={"agent.size": "small"})
    ctx = StageContext(Agent(cfg.agent), cfg.stage("reinforce"), camera_for(cfg.agent))
    shapes = abstract_state(STAGE_DEFS["reinforce"], ctx)  # navigator, question, optimiser, baseline
    fresh = template_state(STAGE_DEFS["reinforce"], ctx, jax.random.key(0))
    assert jax.tree.structure(shapes) == jax.tree.structure(fresh)
    for s, f in zip(jax.tree.leaves(shapes), jax.tree.leaves(fresh)):
        assert (s.shape, s.dtype) == (f.shape, f.dtype)
    assert not any(isinstance(x, jax.Array) for x in jax.tree.leaves(shapes.params))


def test_resume_picks_the_latest_step_and_keeps_max_to_keep(tmp_path):
    state = make_state()
    d = str(tmp_path / "ckpt")
    with Checkpoints(d, StageConfig(), max_to_keep=2) as ck:
        assert ck.restore_latest(state) == (state, None)  # nothing saved yet: start from the template
        saved = {}
        for _ in range(4):
            state = advance(state)
            ck.save(state)
            saved[int(state.step)] = state
        assert ck.all_steps() == [3, 4]
    with Checkpoints(d, StageConfig(), max_to_keep=2) as ck:  # a new process, the same command
        template = make_state()
        restored, step = ck.restore_latest(template)
    assert step == 4
    assert_bitwise_equal(restored, saved[4])


def test_incompatible_config_is_refused_naming_the_field(tmp_path):
    state = make_state()
    d = str(tmp_path / "ckpt")
    with Checkpoints(d, StageConfig()) as ck:
        ck.save(state, step=5)
    other = StageConfig(net=NetConfig(hidden=16))
    with Checkpoints(d, other) as ck:
        with pytest.raises(CheckpointConfigError, match=r"net\.hidden") as err:
            ck.restore_latest(state)
    assert err.value.fields == ["net.hidden"]
    assert "8" in str(err.value) and "16" in str(err.value)
    with Checkpoints(d, StageConfig(net=NetConfig(layers=(4, 5)))) as ck:
        with pytest.raises(CheckpointConfigError, match=r"net\.layers\[1\]"):
            ck.restore_latest(state)


def test_nan_guard_names_step_and_term():
    check_finite({"policy_loss": jnp.float32(0.5), "value_loss": jnp.array([1.0, 2.0])}, step=3)
    with pytest.raises(NonFiniteLossError, match=r"step 12: loss term 'value_loss' is nan") as err:
        check_finite({"policy_loss": jnp.float32(0.5), "value_loss": jnp.array([1.0, jnp.nan])}, step=12)
    assert (err.value.step, err.value.term) == (12, "value_loss")
    with pytest.raises(NonFiniteLossError, match=r"step 7: loss term 'entropy' is -inf"):
        check_finite({"entropy": jnp.float32(-jnp.inf), "kl": jnp.float32(1.0)}, step=7)


def test_params_sha256_stable_and_sensitive():
    state = make_state(seed=0)
    h = params_sha256(state.params)
    assert len(h) == 64
    assert params_sha256(make_state(seed=0).params) == h  # same seed, same fingerprint
    assert params_sha256(jax.tree_util.tree_map(np.asarray, state.params)) == h  # host or device
    changed = state.params["head"]["kernel"].at[1, 0].add(1e-6)
    assert params_sha256({**state.params, "head": {"kernel": changed}}) != h
    retyped = {**state.params, "enc": {**state.params["enc"], "bias": state.params["enc"]["bias"].astype(jnp.float32)}}
    assert params_sha256(retyped) != h  # same values, another dtype
    assert params_sha256(state) == params_sha256(make_state(seed=0))  # whole states too (typed keys)


def test_run_dir_config_metrics_summary(tmp_path):
    run_path = str(tmp_path / "run")
    run = RunDir.open(run_path, StageConfig())
    assert not run.resumed
    with open(os.path.join(run_path, "config.json")) as f:
        cfg = json.load(f)
    assert cfg["net"]["hidden"] == 8 and cfg["net"]["layers"] == [4, 4] and cfg["lr"] == 1e-4
    for step in (1, 2, 3):
        run.log(step, {"loss": jnp.float32(1.0 / step), "advantage": np.float64(0.5), "bad": jnp.nan,
                       "curriculum": 5}, stage="bc")
    lines = open(run.metrics_path).read().splitlines()
    assert len(lines) == 3  # one line per log step, strict JSON (NaN written as null)
    rec = json.loads(lines[1])
    assert rec == {"step": 2, "stage": "bc", "loss": 0.5, "advantage": 0.5, "bad": None, "curriculum": 5}

    state = make_state()
    entry = run.write_summary("bc", 3, {"loss": jnp.float32(0.25)}, state.params)
    run.write_summary("a2c", 9, {"value_loss": 0.1}, state.params, wall_time_s=1.5)
    summary = json.load(open(run.summary_path))
    assert set(summary) == {"bc", "a2c"}
    assert summary["bc"]["params_sha256"] == params_sha256(state.params) == entry["params_sha256"]
    assert summary["bc"]["final_step"] == 3 and summary["bc"]["final_losses"] == {"loss": 0.25}
    assert summary["bc"]["wall_time_s"] >= 0 and summary["a2c"]["wall_time_s"] == 1.5

    # started again with the same config: the same run, resumed; metrics after the checkpoint dropped
    again = RunDir.open(run_path, StageConfig())
    assert again.resumed
    with open(again.metrics_path, "a") as f:
        f.write('{"step": 4, "stage": "bc", "lo')  # a line torn by a SIGKILL
    assert [r["step"] for r in again.read_metrics("bc")] == [1, 2, 3]
    again.truncate_metrics(after_step=2, stage="bc")
    assert [r["step"] for r in again.read_metrics("bc")] == [1, 2]
    assert open(again.metrics_path).read().count("\n") == 2


def test_run_dir_never_overwrites_another_run(tmp_path):
    run_path = str(tmp_path / "run")
    RunDir.open(run_path, StageConfig())
    with pytest.raises(CheckpointConfigError, match=r"run folder .* field\(s\) lr \(lr: the run there has 0.0001, "
                                                    r"this command has 0.0003\)"):
        RunDir.open(run_path, StageConfig(lr=3e-4))
    other = tmp_path / "notarun"
    other.mkdir()
    (other / "results.txt").write_text("keep me")
    with pytest.raises(FileExistsError):
        RunDir.open(str(other), StageConfig())
    assert (other / "results.txt").read_text() == "keep me"


def test_run_dir_checkpoints_carry_the_run_config(tmp_path):
    run = RunDir.open(str(tmp_path / "run"), StageConfig())
    state = make_state()
    state = advance(state, 2)
    with run.checkpoints(max_to_keep=1) as ck:
        ck.save(state)
    with run.checkpoints(max_to_keep=1) as ck:
        restored, step = ck.restore_latest(make_state())
    assert step == 2
    assert_bitwise_equal(restored, state)
