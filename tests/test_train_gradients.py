"""No dead parameters: for every stage, one real batch of the tiny dataset through the stage's own
prepare and loss, and every parameter leaf of every model the stage trains receives a non-zero
gradient. (An encoder layer that no loss reads, handing its random projection downstream, fails
here: that is how the perception CNN's `feature` layer once went unnoticed.)"""

import jax
import jax.numpy as jnp
import pytest

import train_helpers as th
from mindjax.train.loop import build_stage
from mindjax.train.registry import STAGES

# Heads a stage leaves to another on purpose: behaviour cloning and REINFORCE (whose baseline is a
# moving average) never read the critic; a2c trains it.
NOT_TRAINED_BY = {"bc": ("navigator/value",), "reinforce": ("navigator/value",)}


def _path(p):
    return "/".join(str(getattr(k, "key", k)) for k in p)


@pytest.mark.parametrize("stage", STAGES)
def test_every_trained_parameter_gets_a_gradient(tiny, mind_run, tmp_path, stage):
    # the stage as run_stage builds it, in a fresh run taking its frozen models (and a2c / reinforce
    # their start) from the fixture run; frames rendered, not cached (no cache to build for one batch)
    cfg = th.run_config("mind", **{f"{stage}.cache": False})
    with build_stage(stage, tiny, str(tmp_path / "run"), cfg, init_from=mind_run) as built:
        st, ctx, frozen, state = built.stage, built.ctx, built.frozen, built.state
        batch = built.batches.batch_at(0)
    params = state.params
    k_prep, k_loss = jax.random.split(jax.random.key(2))

    @jax.jit
    def grads(params):
        data = st.prepare(ctx, {**frozen, **params}, state.extra, batch, k_prep)
        return jax.grad(lambda p: st.loss(ctx, {**frozen, **p}, state.extra, data, k_loss)[0])(params)

    g = grads(params)
    assert set(g) == set(st.trains)
    skip = NOT_TRAINED_BY.get(stage, ())
    dead = [_path(p) for p, x in jax.tree_util.tree_leaves_with_path(g)
            if not any(_path(p).startswith(s) for s in skip) and not float(jnp.max(jnp.abs(x))) > 0]
    assert not dead, f"stage {stage}: parameters with an all-zero gradient on a real batch: {dead}"
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(g))
