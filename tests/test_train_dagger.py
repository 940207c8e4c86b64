"""The dagger stage (`mindjax.train.dagger`): the rollout's labels are the corrective walker's action
at the pose each step was taken from (an independent call on freshly computed distance fields), and
its loss is the planner's and controller's cross-entropy with those labels where the rule says
(NumPy reference on the same replay), plus bc's loss on the expert's segments."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import train_helpers as th
from mindjax.actions import STOP
from mindjax.scenes.navigation import distance_field
from mindjax.sim.expert import corrective_action
from mindjax.train import bc, dagger
from mindjax.train.agent import Agent
from mindjax.train.batches import BatchSampler
from mindjax.train.loop import camera_for
from mindjax.train.stage import StageBatch, StageContext


def _ce(logits, labels):
    m = logits.max(-1, keepdims=True)
    lp = logits - m - np.log(np.exp(logits - m).sum(-1, keepdims=True))
    return -np.take_along_axis(lp, labels[..., None], -1)[..., 0]


@pytest.fixture(scope="module")
def prepared(ds):
    cfg = th.run_config("pacman")
    agent = Agent(cfg.agent)
    ctx = StageContext(agent, dataclasses.replace(cfg.dagger, cache=False), camera_for(cfg.agent), path_length=200)
    params = agent.init(jax.random.key(0))
    batch = BatchSampler(ds, 4, 0).batch_at(0).questions
    data = jax.jit(lambda b, k: dagger.prepare(ctx, params, None, StageBatch(b), k))(batch, jax.random.key(1))
    return ctx, params, batch, jax.device_get(data)


def test_labels_are_the_corrective_walker_s_at_each_step_s_pose(prepared):
    _, _, b, data = prepared
    traj = data.traj
    df = jax.vmap(distance_field)(b.scene.free, b.scene.grid_origin, b.scene.cell_size, b.target_pose[:, :2])
    at = jax.vmap(jax.vmap(corrective_action, in_axes=(None, None, None, 0)), in_axes=(0, 0, 0, 1), out_axes=1)
    want = np.asarray(at(b.scene.free, df, b.target_pose[:, 2], jnp.asarray(traj.poses[:-1])))
    mask = np.asarray(traj.active & data.valid[None])
    assert mask.sum() > 10
    np.testing.assert_array_equal(np.asarray(traj.labels)[mask], want[mask])
    # the labels vary along a rollout: not one constant action
    assert len(set(np.asarray(traj.labels)[mask].tolist())) > 1


def test_loss_supervises_where_the_rule_says(prepared):
    ctx, params, _, data = prepared
    agent, traj = ctx.agent, data.traj
    q = agent.encode_question(params, data.tokens, data.token_mask)
    rep = jax.device_get(agent.replay(params["navigator"], q, traj.features, traj.minds, traj.actions, traj.planned))
    y, a = np.asarray(traj.labels), np.asarray(traj.actions)
    mask = np.asarray(traj.active & data.valid[None])
    carried = np.concatenate([np.full_like(a[:1], STOP), a[:-1]], 0)
    asked = ~np.asarray(rep.forced) & mask
    # the planner where it chose, or where the walker would have handed control back to it
    to_planner = (np.asarray(rep.planned) | (asked & (y != carried))) & mask
    assert (to_planner & ~np.asarray(rep.planned)).any() or asked.any()
    want_p = (_ce(np.asarray(rep.planner_logits), y) * to_planner).sum() / to_planner.sum()
    want_c = (_ce(np.asarray(rep.controller_logits), (y == carried).astype(int)) * asked).sum() / max(asked.sum(), 1)
    want_bc = bc.loss(ctx, params, None, data.demo, None)[0]
    total, terms, metrics = dagger.loss(ctx, params, None, data, None)
    np.testing.assert_allclose([terms["planner_ce"], terms["controller_ce"], terms["bc_loss"]],
                               [want_p, want_c, want_bc], rtol=1e-5)
    np.testing.assert_allclose(total, want_p + want_c + ctx.config.bc_weight * want_bc, rtol=1e-5)
    np.testing.assert_allclose(metrics["label_agreement"], (a == y)[mask].mean(), rtol=1e-6)
