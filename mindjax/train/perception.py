"""Stage `perception`: the multi-task CNN (RGB, depth, semantic classes) on frames rendered at
random poses of the expert paths."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mindjax.models import semantic_labels
from mindjax.train.stage import Stage, n_actions, render_poses


def prepare(ctx, params, batch, key, extra):
    b = batch["batch"]
    t = jax.random.randint(key, n_actions(b).shape, 0, n_actions(b) + 1)  # a pose index in 0..n
    pose = jnp.take_along_axis(b.poses, t[:, None, None], axis=1)  # (B, 1, 3)
    frame = render_poses(b.scene, pose, ctx.camera)
    labels = jax.vmap(semantic_labels)(frame.segmentation, batch["box_class"])
    return {"rgb": frame.rgb[:, 0], "depth": frame.depth[:, 0], "labels": labels[:, 0]}


def loss(ctx, params, data, extra, key):
    total, parts = ctx.agent.perception.loss(params["perception"], data["rgb"], data["depth"], data["labels"])
    return total, parts


STAGE = Stage(name="perception", trains=("perception",), needs=(), prepare=prepare, loss=loss, key_metric="loss",
              frames=lambda ctx: ctx.config.batch_size, needs_box_classes=True)
