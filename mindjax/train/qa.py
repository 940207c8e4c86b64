"""Stage `qa`: the answerer on the last frames of the expert paths (frozen perception features).

The expert's last `QAConfig.num_frames` frames are those seen at poses n-5 .. n-1 (the stop
is taken from pose n-1, and pose n equals it); paths shorter than that are masked. The
blindfold variant answers from the question alone.

With `recovery_share` > 0, that share of every epoch's rows are the split's recovery
demonstrations (dataset format 5), answered from their *first* frames: the views from a random
pose 0.25-3 m from the target viewpoint, any heading, where a navigator that stops near the target
but not at it stands. Their label is the question's answer, so from frames that do not show the
referent the cross-entropy is least for the answer distribution of the question alone: the
answerer learns to fall back towards the question's prior where it does not see the target,
instead of answering confidently from whatever it sees. Validation stays on the val split's
questions at their targets (oracle navigation).

Training uses dropout (`QAConfig.dropout`); every `QAStageConfig.val_every` updates the loop
measures the deterministic accuracy on the val split (`Stage.validate`), keeps the best
parameters, and stops after `QAStageConfig.patience` checks without improvement (EmbodiedQA's
early stopping on val): the stage's result is its best checkpoint on val, not its last update."""

from __future__ import annotations

import dataclasses
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mindjax import checks
from mindjax.train.stage import (
    Stage, StageConfig, Validation, cross_entropy, masked_mean, n_actions, render_poses,
)


@dataclasses.dataclass(frozen=True)
class QAStageConfig(StageConfig):
    steps: int = 6000  # cheap: the updates read frozen features computed once (mindjax.train.cache)
    batch_size: int = 32
    lr: float = 1e-3
    val_every: int = 100  # updates between accuracy checks on the val split (0: no validation)
    patience: int = 15  # stop after this many checks without a better val accuracy (0: never stop early)
    recovery_share: float = 0.0  # share of each epoch's rows answered from a recovery demonstration's first frames
    # when to stop is the loop's business: runs that differ only in patience share one update
    LOOP_FIELDS: ClassVar[tuple[str, ...]] = StageConfig.LOOP_FIELDS + ("patience",)

    def __post_init__(self):
        super().__post_init__()
        checks.non_negative_int(self, "val_every", "patience")
        checks.number(self, "recovery_share", allow_zero=True)
        if not self.recovery_share < 1:
            checks.bad(self, "recovery_share", "must lie in [0, 1) (0.5: every recovery demonstration once an epoch)")


class Data(NamedTuple):
    feats: jax.Array  # (B, N, F) perception features of the frames answered from (answered_poses), oldest first
    mask: jax.Array  # (B, N) the frame exists (the path is long enough)
    tokens: jax.Array  # (B, Lq)
    token_mask: jax.Array  # (B, Lq)
    answer: jax.Array  # (B,)
    valid: jax.Array  # (B,) not padding


class Extra(NamedTuple):
    val: Validation | None  # the early-stopping record (the loop keeps it); None: val_every 0


def answered_poses(n, recovery, num_frames: int, xp=np):
    """(Q, N) the pose indices a row is answered from, oldest first (-1: none): a question's last
    N poses n-N .. n-1, a recovery demonstration's first N poses 0 .. N-1 (those before its end)."""
    k = xp.arange(num_frames)[None]
    n = xp.asarray(n)[:, None]
    idx = xp.where(xp.asarray(recovery)[:, None], k, n - num_frames + k)
    return xp.where((idx >= 0) & (idx < n), idx, -1)


def cache_poses(ctx, n, recovery):
    return answered_poses(n, recovery, ctx.agent.config.qa.num_frames)


def frozen_frames(ctx, params, view):
    return {"feats": ctx.agent.features(params, view)}


def prepare(ctx, params, extra, batch, key):
    q = batch.questions
    N = ctx.agent.config.qa.num_frames
    idx = answered_poses(n_actions(q), q.recovery, N, xp=jnp)  # (B, N) pose indices, oldest first
    if batch.cache is not None:
        feats = batch.cache["feats"]
    else:
        poses = jnp.take_along_axis(q.poses, jnp.clip(idx, 0)[..., None], axis=1)
        feats = frozen_frames(ctx, params, ctx.agent.view(render_poses(q.scene, poses, ctx.camera)))["feats"]
    return Data(feats=feats, mask=idx >= 0, tokens=q.tokens, token_mask=q.token_mask, answer=q.answer, valid=q.valid)


def loss(ctx, params, extra, data, key):
    """Cross-entropy with dropout when `key` is given; deterministic (validation) when it is None."""
    logits = ctx.agent.qa.answer(params["qa"], data.feats, data.mask, data.tokens, data.token_mask, dropout_key=key)
    ce = masked_mean(cross_entropy(logits, data.answer), data.valid)
    acc = masked_mean((jnp.argmax(logits, -1) == data.answer).astype(jnp.float32), data.valid)
    return ce, {"ce": ce}, {"accuracy": acc}


def init_extra(ctx, params):
    return Extra(val=Validation.start(params) if ctx.config.val_every > 0 else None)


STAGE = Stage(name="qa", config=QAStageConfig, trains=("qa",), needs=("perception",), prepare=prepare, loss=loss,
              Data=Data, Extra=Extra, init_extra=init_extra, key_metric="accuracy",
              frames=lambda ctx: ctx.config.batch_size * ctx.agent.config.qa.num_frames, validate="accuracy",
              cache_poses=cache_poses, frozen_frames=frozen_frames)
