"""No dead parameters: for every stage, one update on a real batch of the tiny dataset, through
the stage's own jitted update, and every parameter leaf of every model the stage trains receives a
non-zero gradient. (An encoder layer that no loss reads, handing its random projection downstream, fails
here: that is how the perception CNN's `feature` layer once went unnoticed.)"""

import jax
import numpy as np
import pytest

import train_helpers as th
from mindjax.train.loop import build_stage
from mindjax.train.registry import STAGES

# Heads a stage leaves to another on purpose: behaviour cloning, DAgger and REINFORCE (whose baseline
# is a moving average) never read the critic; a2c trains it.
NOT_TRAINED_BY = {"bc": ("navigator/value",), "dagger": ("navigator/value",), "reinforce": ("navigator/value",)}


def _path(p):
    return "/".join(str(getattr(k, "key", k)) for k in p)


@pytest.mark.parametrize("stage", STAGES)
def test_every_trained_parameter_gets_a_gradient(tiny, mind_run, tmp_path, stage):
    _check_every_leaf_moves(tiny, mind_run, tmp_path, stage, {})


def test_every_imagery_parameter_gets_a_gradient_with_planner_stepping(tiny, mind_run, tmp_path):
    # the paper's stepping: the loss reads the planner steps only, with the carry held between them
    _check_every_leaf_moves(tiny, mind_run, tmp_path, "imagery", {"agent.imagery.stepping": "planner"})


def _check_every_leaf_moves(tiny, mind_run, tmp_path, stage, extra):
    # the stage's own jitted update, as run_stage builds it (the program the fixture run and other
    # tests compiled), in a fresh run taking its frozen models (and a2c / reinforce their start)
    # from the fixture run; frames rendered, not cached (no cache to build for one batch). Its
    # first Adam step moves a parameter exactly where the gradient is not zero (the moments are that
    # gradient alone: lr * g / (|g| + eps), then clipped by the global norm, which scales all alike)
    cfg = th.run_config("mind", **{f"{stage}.cache": False, **extra})
    with build_stage(stage, tiny, str(tmp_path / "run"), cfg, init_from=mind_run) as built:
        st, state, dp = built.stage, built.state, built.dp
        assert int(state.step) == 0
        before = jax.device_get(state.params)  # (the update donates the state)
        after, terms, _ = built.update(state, built.frozen, dp.shard(built.batches.batch_at(0)))
    after = jax.device_get(after.params)
    assert set(after) == set(st.trains)
    skip = NOT_TRAINED_BY.get(stage, ())
    moved = jax.tree_util.tree_map(lambda a, b: bool(np.any(a != b)), before, after)
    dead = [_path(p) for p, m in jax.tree_util.tree_leaves_with_path(moved)
            if not any(_path(p).startswith(s) for s in skip) and not m]
    assert not dead, f"stage {stage}: parameters with an all-zero gradient on a real batch: {dead}"
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(after)) and np.isfinite(float(terms["loss"]))


def test_every_bc_parameter_gets_a_gradient_with_aux_heads(tiny, mind_run, tmp_path):
    # the auxiliary heads' losses reach the heads and, through the planner's state, what feeds it
    _check_every_leaf_moves(tiny, mind_run, tmp_path, "bc", {"agent.navigator.aux_heads": ["progress", "stop_near"]})
