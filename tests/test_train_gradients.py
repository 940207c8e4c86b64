"""No dead parameters: for every stage, one real batch of the tiny dataset through the stage's own
prepare and loss, and every parameter leaf of every model the stage trains receives a non-zero
gradient. (An encoder layer that no loss reads, handing its random projection downstream, fails
here: that is how the perception CNN's `feature` layer once went unnoticed.)"""

import jax
import jax.numpy as jnp
import pytest

import train_helpers as th
from mindjax.data import load_dataset
from mindjax.train.agent import Agent
from mindjax.train.config import STAGES
from mindjax.train.loop import STAGE_DEFS, StageData, camera_for, frozen_params, load_stage_params, template_state
from mindjax.train.stage import StageContext

# Heads a stage leaves to another on purpose: behaviour cloning and REINFORCE (whose baseline is a
# moving average) never read the critic; a2c trains it.
NOT_TRAINED_BY = {"bc": ("navigator/value",), "reinforce": ("navigator/value",)}


def _path(p):
    return "/".join(str(getattr(k, "key", k)) for k in p)


@pytest.mark.parametrize("stage", STAGES)
def test_every_trained_parameter_gets_a_gradient(tiny, mind_run, stage):
    ds = load_dataset(tiny)
    cfg = th.run_config("mind")
    st = STAGE_DEFS[stage]
    ctx = StageContext(Agent(cfg.agent), cfg.stage(stage), camera_for(cfg.agent), path_length=int(ds.config.max_actions))
    frozen = frozen_params(st, cfg, ctx.camera, mind_run, None)
    state = template_state(st, ctx, jax.random.key(1))
    params = state.params
    if st.init_from:
        params = load_stage_params([mind_run], st.init_from, cfg, ctx.camera, st.trains)
    batch = StageData(ds, ctx.config.batch_size, 0, box_class=st.needs_box_classes).batch_at(0)
    k_prep, k_loss = jax.random.split(jax.random.key(2))

    @jax.jit
    def grads(params):
        data = st.prepare(ctx, {**frozen, **params}, batch, k_prep, state.extra)
        return jax.grad(lambda p: st.loss(ctx, {**frozen, **p}, data, state.extra, k_loss)[0])(params)

    g = grads(params)
    assert set(g) == set(st.trains)
    skip = NOT_TRAINED_BY.get(stage, ())
    dead = [_path(p) for p, x in jax.tree_util.tree_leaves_with_path(g)
            if not any(_path(p).startswith(s) for s in skip) and not float(jnp.max(jnp.abs(x))) > 0]
    assert not dead, f"stage {stage}: parameters with an all-zero gradient on a real batch: {dead}"
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(g))
