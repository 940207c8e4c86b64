"""Stage `qa`: the answerer on the last frames of the expert paths (frozen perception features).

The expert's last `QAConfig.num_frames` frames are those seen at poses n-5 .. n-1 (the stop
is taken from pose n-1, and pose n equals it); paths shorter than that are masked. The
blindfold variant answers from the question alone.

Training uses dropout (`QAConfig.dropout`); every `QAStageConfig.val_every` updates the loop
measures the deterministic accuracy on the val split (`Stage.validate`), keeps the best
parameters, and stops after `QAStageConfig.patience` checks without improvement (EmbodiedQA's
early stopping on val): the stage's result is its best checkpoint on val, not its last update."""

from __future__ import annotations

import jax.numpy as jnp

from mindjax.train.cache import last_poses
from mindjax.train.stage import Stage, cross_entropy, masked_mean, n_actions, render_poses


def cache_poses(ctx, n):
    return last_poses(n, ctx.agent.config.qa.num_frames)


def frozen_frames(ctx, params, rgb):
    return {"feats": ctx.agent.features(params, rgb)}


def prepare(ctx, params, batch, key, extra):
    """The perception features of the expert's last frames, {"feats" (B, N, F), "mask" (B, N)}."""
    b = batch["batch"]
    N = ctx.agent.config.qa.num_frames
    idx = n_actions(b)[:, None] - N + jnp.arange(N)[None]  # (B, N) pose indices, oldest first
    if "cache" in batch:
        feats = batch["cache"]["feats"]
    else:
        poses = jnp.take_along_axis(b.poses, jnp.clip(idx, 0)[..., None], axis=1)
        feats = frozen_frames(ctx, params, render_poses(b.scene, poses, ctx.camera).rgb)["feats"]
    return {"feats": feats, "mask": idx >= 0, "tokens": b.tokens, "token_mask": b.token_mask, "answer": b.answer,
            "valid": b.valid}


def loss(ctx, params, data, extra, key):
    """Cross-entropy with dropout when `key` is given; deterministic (validation) when it is None."""
    logits = ctx.agent.qa.answer(params["qa"], data["feats"], data["mask"], data["tokens"], data["token_mask"],
                                 dropout_key=key)
    ce = masked_mean(cross_entropy(logits, data["answer"]), data["valid"])
    acc = masked_mean((jnp.argmax(logits, -1) == data["answer"]).astype(jnp.float32), data["valid"])
    return ce, {"ce": ce, "accuracy": acc}


STAGE = Stage(name="qa", trains=("qa",), needs=("perception",), prepare=prepare, loss=loss, key_metric="accuracy",
              frames=lambda ctx: ctx.config.batch_size * ctx.agent.config.qa.num_frames, validate="accuracy",
              cache_poses=cache_poses, frozen_frames=frozen_frames)
