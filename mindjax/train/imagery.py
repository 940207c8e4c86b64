"""Stage `imagery`: the MDN-RNN on expert trajectories encoded by the frozen VAE.

Each sequence is a random window of `window` actions of an expert path; the input at step t
is (m_t, a_t), the target the code `ahead` (k) actions later, m_{t+k}, with m = the VAE
posterior mean of the frame. Steps whose target lies past the path's end are masked out.
Adam at lr 1e-5 with global-norm gradient clipping, as in the paper."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mindjax.train.stage import Stage, gather_steps, n_actions, render_poses


def prepare(ctx, params, batch, key, extra):
    batch = batch["batch"]
    W, k = ctx.config.window, ctx.config.ahead
    n = n_actions(batch)
    start = jax.random.randint(key, n.shape, 0, jnp.maximum(n - k, 0) + 1)
    poses = gather_steps(batch.poses, start, W + k)  # (B, W + k, 3)
    codes = ctx.agent.code(params, render_poses(batch.scene, poses, ctx.camera).rgb)  # (B, W + k, D)
    actions = gather_steps(batch.actions, start, W)
    t = start[:, None] + jnp.arange(W)[None]
    mask = (t + k <= n[:, None]) & (t < n[:, None])
    tm = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731  time-major
    return {"ms": tm(codes[:, :W]), "actions": tm(actions), "targets": tm(codes[:, k:]), "mask": tm(mask)}


def loss(ctx, params, data, extra, key):
    nll = ctx.agent.imagery.loss(params["imagery"], data["ms"], data["actions"], data["targets"], data["mask"])
    return nll, {"nll": nll}


STAGE = Stage(name="imagery", trains=("imagery",), needs=("vae",), prepare=prepare, loss=loss, key_metric="nll",
              frames=lambda ctx: ctx.config.batch_size * (ctx.config.window + ctx.config.ahead))
