"""The targets' distance fields solved once per split (mindjax.data.targets): the very fields the
rollout solves itself, shared by the questions of one target, and a rollout from them the same as
one that solves them."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import train_helpers as th
from mindjax.data.loader import Loader
from mindjax.data.targets import TargetFields, target_fields
from mindjax.sim.env import EnvConfig, EQAEnv, make_episode
from mindjax.train.agent import Agent
from mindjax.train.episodes import run_episodes, spawn_episodes
from mindjax.train.loop import camera_for


def test_fields_are_the_rollouts_own_and_shared_by_a_target(ds):
    split = ds["train"]
    lazy = TargetFields(split)
    sel = np.flatnonzero(split.selected)
    first = lazy.gather(sel[:3])
    assert lazy.solved.sum() == len(np.unique(lazy.row[sel[:3]])), "a field is solved when it is first asked for"
    fields = TargetFields(split)
    fields.solve()  # every target of the split
    assert fields.solved.all()
    np.testing.assert_array_equal(first, fields.gather(sel[:3]))
    q = split.questions
    keys = [(int(q["house"][i]), *map(float, q["target_pose"][i][:2])) for i in sel]
    assert len(set(keys)) == len(fields) < len(sel), "one field per distinct target, and some are shared"
    for a in range(len(sel)):
        for b in range(a + 1, len(sel)):
            assert (fields.row[sel[a]] == fields.row[sel[b]]) == (keys[a] == keys[b])
    # what run_episodes solves for a batch without them (make_episode, vmapped and jitted), to the bit
    loader = Loader(ds, "train", 8)
    solve = jax.jit(jax.vmap(make_episode))
    for s in range(0, len(sel), 8):
        idx = np.resize(sel[s:s + 8], 8)
        b = loader.batch(idx)
        want = np.asarray(solve(b.scene, b.start_pose, b.target_pose[:, :2]).distance)
        np.testing.assert_array_equal(fields.gather(idx), want)
    unselected = np.flatnonzero(~split.selected)
    if len(unselected):
        with pytest.raises(ValueError, match="not selected questions"):
            fields.gather(unselected[:1])
    assert target_fields(split) is target_fields(split), "solved once per split"


def test_rollout_from_the_fields_is_the_rollout_that_solves_them(ds):
    cfg = th.run_config("pacman")
    agent = Agent(cfg.agent)
    params = agent.init(jax.random.key(3))
    env = EQAEnv(EnvConfig(camera=camera_for(cfg.agent), max_actions=8))
    idx = np.flatnonzero(ds["train"].selected)[:4]
    with_fields = Loader(ds, "train", 4, target_fields=True).batch(idx)
    without = Loader(ds, "train", 4).batch(idx)
    assert without.target_distance is None and with_fields.target_distance.shape[0] == 4
    roll = jax.jit(functools.partial(run_episodes, agent, env, driver="random"))
    key = jax.random.key(5)
    level = jnp.array([0, 1, 2, 0], jnp.int32)
    a = jax.device_get(roll(params, key, spawn_episodes(with_fields, level)))
    b = jax.device_get(roll(params, key, spawn_episodes(without, level)))
    for f in ("dist", "poses", "r_p", "actions", "active", "final_logits"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert np.isfinite(a.dist).all() and (a.dist[0] > 0).all()
