"""Stage `imagery`: the MDN-RNN on expert trajectories encoded by the frozen VAE.

Each sequence is a random window of `window` actions of an expert path; the input at step t
is (m_t, a_t), the target the code `ahead` (k) actions later, m_{t+k}, with m = the VAE
posterior mean of the frame. Steps whose target lies past the path's end are masked out.
Adam at lr 1e-5 with global-norm gradient clipping, as in the paper."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mindjax import checks
from mindjax.train.cache import path_poses
from mindjax.train.stage import Stage, StageConfig, frames_at, gather_steps, n_actions


@dataclasses.dataclass(frozen=True)
class ImageryStageConfig(StageConfig):
    lr: float = 1e-5  # the paper's
    grad_clip: float = 1.0
    ahead: int = 5  # k: the target is the code k actions ahead
    window: int = 32  # actions per training sequence (a random window of the expert path)

    def __post_init__(self):
        super().__post_init__()
        checks.positive_int(self, "ahead", "window")


class Data(NamedTuple):  # time-major (W, B, ...)
    ms: jax.Array  # (W, B, D) the codes m_t
    actions: jax.Array  # (W, B) a_t
    targets: jax.Array  # (W, B, D) m_{t+k}
    mask: jax.Array  # (W, B) the target lies on the path


def prepare(ctx, params, extra, batch, key):
    q = batch.questions
    W, k = ctx.config.window, ctx.config.ahead
    n = n_actions(q)
    start = jax.random.randint(key, n.shape, 0, jnp.maximum(n - k, 0) + 1)
    codes = frames_at(ctx, STAGE, params, batch, start, W + k)["codes"]  # (B, W + k, D)
    actions = gather_steps(q.actions, start, W)
    t = start[:, None] + jnp.arange(W)[None]
    mask = (t + k <= n[:, None]) & (t < n[:, None])
    tm = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731  time-major
    return Data(ms=tm(codes[:, :W]), actions=tm(actions), targets=tm(codes[:, k:]), mask=tm(mask))


def cache_poses(ctx, n):
    return path_poses(n, ctx.path_length + 1)


def frozen_frames(ctx, params, rgb):
    return {"codes": ctx.agent.code(params, rgb)}


def loss(ctx, params, extra, data, key):
    nll = ctx.agent.imagery.loss(params["imagery"], data.ms, data.actions, data.targets, data.mask)
    return nll, {"nll": nll}, {}


STAGE = Stage(name="imagery", config=ImageryStageConfig, trains=("imagery",), needs=("vae",), prepare=prepare,
              loss=loss, Data=Data, key_metric="nll",
              frames=lambda ctx: ctx.config.batch_size * (ctx.config.window + ctx.config.ahead),
              cache_poses=cache_poses, frozen_frames=frozen_frames)
