"""What the fixture run's models learned, measured on held-out data (the tiny dataset's val split:
houses no training batch came from) against the naive answer each could have learned instead:

- the perception model's semantic and depth heads beat, on val frames, the per-pixel constant
  predictor fitted to train frames (the majority class and the mean depth of each pixel);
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
from mindjax.models import observation, semantic_labels
from mindjax.train import bc, imagery
from mindjax.train.agent import Agent
from mindjax.train.batches import BatchSampler
from mindjax.train.loop import camera_for
from mindjax.train.restore import load_stage_params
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
    data = BatchSampler(ds, size, 0, split=split)
    return [data.batch_at(i) for i in range(min(n, -(-len(data.loader.indices) // size)))]


def _path_frames(ds, split, camera, every=4, n_batches=2):
    """Frames at every `every`-th pose of the expert paths of a few batches of `split`."""
    render = jax.jit(lambda scene, poses: render_poses(scene, poses, camera).rgb)
    out = []
    for batch in _batches(ds, split, n_batches):
        b = batch.questions
        t = np.arange(0, b.poses.shape[1], every)
        rgb = np.asarray(render(b.scene, b.poses[:, t]))
        keep = (t[None] <= np.asarray(n_actions(b))[:, None]) & np.asarray(b.valid)[:, None]
        out.append(rgb[keep])
    return np.concatenate(out)


def _path_views(ds, split, camera, every=4, n_batches=2):
    """(rgb, depth, semantic labels) at every `every`-th pose of the expert paths of a few batches."""
    def views(scene, poses, box_class):
        f = render_poses(scene, poses, camera)
        return f.rgb, f.depth, jax.vmap(semantic_labels)(f.segmentation, box_class)

    views = jax.jit(views)
    out = []
    sampler = BatchSampler(ds, 16, 0, split=split, box_class=True)
    for i in range(n_batches):
        batch = sampler.batch_at(i)
        b = batch.questions
        t = np.arange(0, b.poses.shape[1], every)
        got = [np.asarray(x) for x in views(b.scene, b.poses[:, t], batch.box_class)]
        keep = (t[None] <= np.asarray(n_actions(b))[:, None]) & np.asarray(b.valid)[:, None]
        out.append([x[keep] for x in got])
    return [np.concatenate(x) for x in zip(*out)]


def test_perception_heads_beat_the_per_pixel_constant_on_held_out_frames(learned):
    ds, cfg, agent, camera, params = learned
    (_, train_depth, train_sem), (rgb, depth, sem) = (_path_views(ds, s, camera) for s in ("train", "val"))
    assert len(rgb) > 200
    pc = agent.perception.config
    out = jax.jit(lambda p, r, d: agent.perception.predict(p, observation(r, d, pc)))(params["perception"], rgb, depth)
    classes = int(out["semantic_logits"].shape[-1])
    majority = np.apply_along_axis(lambda x: np.bincount(x, minlength=classes).argmax(), 0, train_sem)
    acc = float(np.mean(np.asarray(out["semantic_logits"]).argmax(-1) == sem))
    const_acc = float(np.mean(majority[None] == sem))
    err = float(np.mean((np.asarray(out["depth"]) - depth) ** 2))
    const_err = float(np.mean((train_depth.mean(0)[None] - depth) ** 2))
    # measured: accuracy 0.81 against the constant's 0.74, depth error 0.61 of the constant's (200
    # updates of 16 frames); 40 updates of 4 frames: 0.73 (the global majority class everywhere)
    # and 1.4 times the constant's error
    assert acc > const_acc + 0.03, (acc, const_acc)
    assert err < 0.8 * const_err, (err, const_err)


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
        d = imagery.prepare(ctx, p, imagery.STAGE.init_extra(ctx, p), batch, key)
        _, mix = agent.imagery.observe(p["imagery"], agent.imagery.initial_carry(d.actions.shape[1:]), d.ms, d.actions)
        w = d.mask[..., None].astype(jnp.float32)
        sq = lambda x: jnp.sum((x - d.targets) ** 2 * w)  # noqa: E731
        return sq(imagery_lib.mean(mix)), sq(d.ms)

    got = np.array([errors(params, batch, jax.random.key(i)) for i, batch in enumerate(_batches(ds, "val", 3))])
    model, copy = got.sum(0)
    assert copy > 0
    # measured: 0.66 of copying's squared error (k = 5 actions ahead); an untrained model predicts
    # codes near 0 and a VAE whose codes do not vary makes copying exact
    assert model < 0.85 * copy, (model, copy)


def test_bc_beats_the_action_prior_on_held_out_paths(learned):
    """Teacher-forced on what BC trains (segments from a fresh start 1 .. window actions before the
    end of a path, to its stop), the planner's decisions on val beat the action prior: the label
    frequencies of the planner's steps on train, in accuracy and in log-loss. (The navigator's
    accuracy over all steps is no test: carrying the last action on, as an untrained controller
    does, scores well on the expert's long straight runs and turns in place.)"""
    ds, cfg, agent, camera, params = learned
    L = int(ds.config.max_actions)
    ctx = StageContext(agent, dataclasses.replace(cfg.bc, cache=False), camera, path_length=L)

    @jax.jit
    def decisions(p, batch, key):  # the expert's action, the planner's log-probs, where it chose
        d = bc.prepare(ctx, p, bc.init_extra(ctx, p)._replace(level=jnp.int32(10 * L)), batch, key)
        q = agent.encode_question(p, d.tokens, d.token_mask)
        rep = agent.replay(p["navigator"], q, d.feats, d.minds, d.actions)
        return d.actions, jax.nn.log_softmax(rep.planner_logits, -1), rep.planned & d.mask

    labels = [np.asarray(a)[np.asarray(m)] for a, _, m in
              (decisions(params, b, jax.random.key(i)) for i, b in enumerate(_batches(ds, "train", 8)))]
    prior = np.bincount(np.concatenate(labels), minlength=4) / sum(map(len, labels))
    hits = nll = prior_hits = prior_nll = n = 0
    for i, batch in enumerate(_batches(ds, "val", 8) * 2):  # every val path, twice: two segments each
        a, logp, m = (np.asarray(x) for x in decisions(params, batch, jax.random.key(100 + i)))
        a, logp = a[m], logp[m]
        hits, prior_hits = hits + (logp.argmax(-1) == a).sum(), prior_hits + (a == prior.argmax()).sum()
        nll, prior_nll = nll - np.take_along_axis(logp, a[:, None], 1).sum(), prior_nll - np.log(prior[a]).sum()
        n += len(a)
    acc, prior_acc, nll, prior_nll = hits / n, prior_hits / n, nll / n, prior_nll / n
    # measured on 209 planner steps: accuracy 0.50 against the prior's 0.37, log-loss 1.14 against
    # 1.31 (200 updates of 16 segments); the untrained navigator: 0.34 and 1.38
    assert acc > prior_acc + 0.06 and nll < prior_nll - 0.05, (acc, prior_acc, nll, prior_nll)
