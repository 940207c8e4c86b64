"""Stage `perception`: the multi-task CNN (RGB, depth, semantic classes) on frames rendered at
random poses of the expert paths."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax

from mindjax.models import semantic_labels
from mindjax.train.stage import Stage, StageConfig, frame_on_path


@dataclasses.dataclass(frozen=True)
class PerceptionStageConfig(StageConfig):
    steps: int = 1500
    batch_size: int = 32
    lr: float = 1e-3


class Data(NamedTuple):
    rgb: jax.Array  # (B, H, W, 3) one frame per question
    depth: jax.Array  # (B, H, W)
    labels: jax.Array  # (B, H, W) semantic classes


def prepare(ctx, params, extra, batch, key):
    frame = frame_on_path(ctx, batch.questions, key)
    labels = jax.vmap(semantic_labels)(frame.segmentation, batch.box_class)
    return Data(rgb=frame.rgb[:, 0], depth=frame.depth[:, 0], labels=labels[:, 0])


def loss(ctx, params, extra, data, key):
    total, terms = ctx.agent.perception.loss(params["perception"], data.rgb, data.depth, data.labels)
    return total, terms, {}


STAGE = Stage(name="perception", config=PerceptionStageConfig, trains=("perception",), needs=(), prepare=prepare,
              loss=loss, Data=Data, key_metric="loss", frames=lambda ctx: ctx.config.batch_size,
              needs_box_classes=True)
