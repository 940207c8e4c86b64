"""What the fixture run's models learned, measured on held-out data (the tiny dataset's val split:
houses no training batch came from) against the naive answer each could have learned instead:

- the VAE reconstructs val frames better than the mean training frame does (a collapsed VAE draws
  the mean image);
- the imagery model predicts the code k actions ahead better than copying the present code;
- behaviour cloning's teacher-forced action accuracy on val beats always taking the expert's most
  frequent action (the action prior);
- (the answerer beating itself with frames shuffled across questions: tests/test_train_qa.py).

A training loss that falls shows none of this: learning the mean frame or the action prior lowers
it too."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import train_helpers as th
from mindjax.data import load_dataset
from mindjax.models import imagery as imagery_lib
from mindjax.train import bc, imagery
from mindjax.train.agent import Agent
from mindjax.train.loop import StageData, camera_for, load_stage_params
from mindjax.train.stage import StageContext, n_actions, render_poses


@pytest.fixture(scope="module")
def learned(tiny, mind_run):
    cfg = th.fixture_config()
    agent, camera = Agent(cfg.agent), camera_for(cfg.agent)
    params = {}
    for stage, models in (("perception", ("perception",)), ("vae", ("vae",)), ("imagery", ("imagery",)),
                          ("bc", ("navigator", "question"))):
        params.update(load_stage_params([mind_run], stage, cfg, camera, models))
    return load_dataset(tiny), cfg, agent, camera, params


def _batches(ds, split, n, size=16):
    data = StageData(ds, size, 0, split=split)
    return [data.batch_at(i) for i in range(min(n, -(-len(data.loader.indices) // size)))]


def _path_frames(ds, split, camera, every=4, n_batches=2):
    """Frames at every `every`-th pose of the expert paths of a few batches of `split`."""
    render = jax.jit(lambda scene, poses: render_poses(scene, poses, camera).rgb)
    out = []
    for batch in _batches(ds, split, n_batches):
        b = batch["batch"]
        t = np.arange(0, b.poses.shape[1], every)
        rgb = np.asarray(render(b.scene, b.poses[:, t]))
        keep = (t[None] <= np.asarray(n_actions(b))[:, None]) & np.asarray(b.valid)[:, None]
        out.append(rgb[keep])
    return np.concatenate(out)


def test_vae_reconstructs_held_out_frames_better_than_the_mean_frame(learned):
    ds, cfg, agent, camera, params = learned
    train, val = _path_frames(ds, "train", camera), _path_frames(ds, "val", camera)
    assert len(train) > 200 and len(val) > 200
    recon = jax.jit(lambda p, x: agent.vae.decode(p, agent.vae.encode(p, x)[0]))
    err = float(np.mean((np.asarray(recon(params["vae"], jnp.asarray(val))) - val) ** 2))
    mean_err = float(np.mean((train.mean(0) - val) ** 2))
    # measured: 0.69 of the mean frame's error (300 updates of 16 frames); a VAE at its
    # initialisation or collapsed to the mean image is at 1 or above
    assert err < 0.85 * mean_err, (err, mean_err)


def test_imagery_predicts_held_out_codes_better_than_copying_the_present(learned):
    ds, cfg, agent, camera, params = learned
    ctx = StageContext(agent, dataclasses.replace(cfg.imagery, cache=False), camera,
                       path_length=int(ds.config.max_actions))

    @jax.jit
    def errors(p, batch, key):
        d = imagery.prepare(ctx, p, batch, key, {})
        _, mix = agent.imagery.observe(p["imagery"], agent.imagery.initial_carry(d["actions"].shape[1:]),
                                       d["ms"], d["actions"])
        w = d["mask"][..., None].astype(jnp.float32)
        sq = lambda x: jnp.sum((x - d["targets"]) ** 2 * w)  # noqa: E731
        return sq(imagery_lib.mean(mix)), sq(d["ms"])

    got = np.array([errors(params, batch, jax.random.key(i)) for i, batch in enumerate(_batches(ds, "val", 3))])
    model, copy = got.sum(0)
    assert copy > 0
    # measured: 0.66 of copying's squared error (k = 5 actions ahead); an untrained model predicts
    # codes near 0 and a VAE whose codes do not vary makes copying exact
    assert model < 0.85 * copy, (model, copy)


def test_bc_beats_the_action_prior_on_held_out_paths(learned):
    ds, cfg, agent, camera, params = learned
    L = int(ds.config.max_actions)
    ctx = StageContext(agent, dataclasses.replace(cfg.bc, window=L, spawn="level", cache=False), camera, path_length=L)

    @jax.jit
    def accuracy(p, batch):  # teacher-forced, over whole paths (the window starts at the first action)
        d = bc.prepare(ctx, p, batch, jax.random.key(0), {"level": jnp.int32(10 * L)})
        _, m = bc.loss(ctx, p, d, {}, None)
        return m["action_accuracy"] * jnp.sum(d["mask"]), d["actions"], d["mask"]

    counts = np.zeros(4)
    for batch in _batches(ds, "train", 4):
        b = batch["batch"]
        counts += np.bincount(np.asarray(b.actions)[np.asarray(b.action_mask) & np.asarray(b.valid)[:, None]],
                              minlength=4)[:4]
    prior = int(np.argmax(counts))
    hits = steps = prior_hits = 0
    for batch in _batches(ds, "val", 3):
        h, a, m = accuracy(params, batch)
        a, m = np.asarray(a), np.asarray(m)
        hits, steps, prior_hits = hits + float(h), steps + m.sum(), prior_hits + (a[m] == prior).sum()
    acc, prior_acc = hits / steps, prior_hits / steps
    # measured: 0.51 against the prior's 0.37 (200 updates of 16 paths; repeating the previous action: 0.56)
    assert acc > prior_acc + 0.08, (acc, prior_acc)
