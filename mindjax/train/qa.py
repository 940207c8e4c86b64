"""Stage `qa`: the answerer on the last frames of the expert paths (frozen perception features).

The expert's last `QAConfig.num_frames` frames are those seen at poses n-5 .. n-1 (the stop
is taken from pose n-1, and pose n equals it); paths shorter than that are masked. The
blindfold variant answers from the question alone."""

from __future__ import annotations

import jax.numpy as jnp

from mindjax.train.stage import Stage, cross_entropy, masked_mean, n_actions, render_poses


def prepare(ctx, params, batch, key, extra):
    batch = batch["batch"]
    agent = ctx.agent
    N = agent.config.qa.num_frames
    idx = n_actions(batch)[:, None] - N + jnp.arange(N)[None]  # (B, N) pose indices, oldest first
    poses = jnp.take_along_axis(batch.poses, jnp.clip(idx, 0)[..., None], axis=1)
    if agent.config.variant == "blindfold":
        feats = jnp.zeros(idx.shape + (agent.config.perception.feature_dim,), jnp.float32)
    else:
        feats = agent.features(params, render_poses(batch.scene, poses, ctx.camera).rgb)
    return {"feats": feats, "mask": idx >= 0, "tokens": batch.tokens, "token_mask": batch.token_mask,
            "answer": batch.answer, "valid": batch.valid}


def loss(ctx, params, data, extra, key):
    logits = ctx.agent.qa.answer(params["qa"], data["feats"], data["mask"], data["tokens"], data["token_mask"])
    ce = masked_mean(cross_entropy(logits, data["answer"]), data["valid"])
    acc = masked_mean((jnp.argmax(logits, -1) == data["answer"]).astype(jnp.float32), data["valid"])
    return ce, {"ce": ce, "accuracy": acc}


STAGE = Stage(name="qa", trains=("qa",), needs=("perception",), prepare=prepare, loss=loss, key_metric="accuracy",
              frames=lambda ctx: ctx.config.batch_size * ctx.agent.config.qa.num_frames)
