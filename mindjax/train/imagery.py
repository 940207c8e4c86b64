"""Stage `imagery`: the MDN-RNN on expert trajectories encoded by the frozen VAE.

Each sequence is a random window of `window` actions of an expert path, with m = the VAE
posterior mean of the frame; the input at step t is (m_t, a_t). The target depends on the
model's `ImageryConfig.stepping` (mindjax.models.imagery):
- "action": the model steps at every action; the target is the code `ahead` (k) actions later,
  m_{t+k}. Steps whose target lies past the path's end are masked out.
- "planner" (the paper's): the model steps at the planner's steps of the window only, as the
  expert's actions carried out from the window's start give them (`expert_planner_steps`: the
  first step, each change of action, each `max_repeats`-th repeat); the target of a planner step
  is the code at the next one, at most `max_repeats` actions on. The stop (no next step) and
  steps whose next planner step lies past the path's end are masked out; the window reads
  `max_repeats` frames past its end so that every other planner step has its target.
Adam at lr 1e-5 with global-norm gradient clipping, as in the paper."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mindjax import checks
from mindjax.models.navigator import expert_planner_steps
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
    targets: jax.Array  # (W, B, D) the future code (m_{t+k}, or the next planner step's)
    mask: jax.Array  # (W, B) the step is trained: its target lies on the path
    steps: jax.Array  # (W, B) the model steps here (every step, or the planner's)


def horizon(ctx) -> int:
    """Actions past a window's end whose frames it reads: k, or `max_repeats` with planner stepping."""
    c = ctx.agent.config
    return c.navigator.max_repeats if c.imagery.stepping == "planner" else ctx.config.ahead


def next_steps(steps):
    """(T, ...) int: for each t, the first s > t with steps[s] (T where there is none)."""
    T = steps.shape[0]
    idx = jnp.where(steps, jnp.arange(T).reshape((T,) + (1,) * (steps.ndim - 1)), T)
    after = jnp.concatenate([idx[1:], jnp.full_like(idx[:1], T)], 0)
    return jax.lax.cummin(after, axis=0, reverse=True)


def prepare(ctx, params, extra, batch, key):
    q = batch.questions
    W, k = ctx.config.window, horizon(ctx)
    n = n_actions(q)
    tm = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731  time-major
    if ctx.agent.config.imagery.stepping == "action":
        start = jax.random.randint(key, n.shape, 0, jnp.maximum(n - k, 0) + 1)
        codes = frames_at(ctx, STAGE, params, batch, start, W + k)["codes"]  # (B, W + k, D)
        actions = gather_steps(q.actions, start, W)
        t = start[:, None] + jnp.arange(W)[None]
        mask = (t + k <= n[:, None]) & (t < n[:, None])
        return Data(ms=tm(codes[:, :W]), actions=tm(actions), targets=tm(codes[:, k:]), mask=tm(mask),
                    steps=jnp.ones((W,) + n.shape, bool))
    start = jax.random.randint(key, n.shape, 0, jnp.maximum(n - 1, 0) + 1)
    codes = tm(frames_at(ctx, STAGE, params, batch, start, W + k)["codes"])  # (W + k, B, D)
    actions = tm(gather_steps(q.actions, start, W + k))
    on_path = (start[None, :] + jnp.arange(W + k)[:, None]) < n[None, :]  # (W + k, B)
    steps = expert_planner_steps(actions, ctx.agent.config.navigator.max_repeats) & on_path
    nxt = next_steps(steps)[:W]  # (W, B)
    targets = jnp.take_along_axis(codes, jnp.minimum(nxt, W + k - 1)[..., None], axis=0)
    mask = steps[:W] & (nxt < W + k)
    return Data(ms=codes[:W], actions=actions[:W], targets=targets, mask=mask, steps=steps[:W])


def frozen_frames(ctx, params, view):
    return {"codes": ctx.agent.code(params, view)}


def loss(ctx, params, extra, data, key):
    steps = data.steps if ctx.agent.config.imagery.stepping == "planner" else None
    nll = ctx.agent.imagery.loss(params["imagery"], data.ms, data.actions, data.targets, data.mask, steps)
    return nll, {"nll": nll}, {}


STAGE = Stage(name="imagery", config=ImageryStageConfig, trains=("imagery",), needs=("vae",), agrees_with=("vae",),
              prepare=prepare, loss=loss, Data=Data, key_metric="nll",
              frames=lambda ctx: ctx.config.batch_size * (ctx.config.window + horizon(ctx)),
              cache_poses=path_poses, frozen_frames=frozen_frames)
