"""Stage `vae`: the mental autoencoder (beta-VAE) on frames at random poses of the expert paths
(Adam, lr 1e-4 as in the paper; `VAEStageConfig.beta` weighs the KL term, `free_bits` the nats
per latent dimension it leaves free)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mindjax.train.stage import Stage, n_actions, render_poses


def prepare(ctx, params, batch, key, extra):
    batch = batch["batch"]
    t = jax.random.randint(key, n_actions(batch).shape, 0, n_actions(batch) + 1)
    pose = jnp.take_along_axis(batch.poses, t[:, None, None], axis=1)
    return {"rgb": render_poses(batch.scene, pose, ctx.camera).rgb[:, 0]}


def loss(ctx, params, data, extra, key):
    return ctx.agent.vae.loss(params["vae"], key, data["rgb"], beta=ctx.config.beta, free_bits=ctx.config.free_bits)


STAGE = Stage(name="vae", trains=("vae",), needs=(), prepare=prepare, loss=loss, key_metric="recon",
              frames=lambda ctx: ctx.config.batch_size)
