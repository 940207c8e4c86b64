"""What every training stage is made of, and the one jitted update they all share.

A stage says which models it trains and which frozen ones it reads, and gives two functions:

    prepare(ctx, params, batch, key, extra) -> data       no gradient: render frames, encode with
                                                          frozen models, or roll out episodes
    loss(ctx, params, data, extra, key) -> (loss, metrics)  differentiated w.r.t. the trained models

plus `init_extra` / `after_update` for state carried between updates (the BC curriculum, the
REINFORCE baseline). None of them may read the stage config's loop fields (steps, cadences, split,
questions: mindjax.train.loop.LOOP_FIELDS): runs differing only there share one update. `loss` is called with key=None for validation (no dropout). `make_update` turns a stage into `update(state, frozen, batch) ->
(state, metrics)`, jitted by the caller: prepare, value_and_grad(loss), clip, Adam, after_update.
The update's randomness is `fold_in(state.key, state.step)`, so an update depends only on the
state and the batch: a resumed run replays the same updates bit for bit.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import optax

from mindjax.data.loader import Batch
from mindjax.sim.camera import CameraConfig, render
from mindjax.train.agent import Agent
from mindjax.train.checkpoint import TrainState
from mindjax.train.config import StageConfig


@dataclasses.dataclass(frozen=True)
class StageContext:
    """What a stage's functions close over (static under jit)."""

    agent: Agent
    config: StageConfig
    camera: CameraConfig
    path_length: int = 200  # the dataset's longest expert path (DataConfig.max_actions)


@dataclasses.dataclass(frozen=True)
class Stage:
    name: str
    trains: tuple[str, ...]  # models whose parameters this stage updates
    needs: tuple[str, ...]  # frozen models it reads (from earlier stages)
    prepare: Callable
    loss: Callable
    key_metric: str  # shown on the progress bar
    frames: Callable[[StageContext], int]  # frames rendered (or env steps taken) per update
    init_from: Optional[str] = None  # the stage whose final parameters initialise `trains`
    init_extra: Callable[[StageContext], dict] = lambda ctx: {}
    after_update: Callable = lambda ctx, extra, metrics, step: (extra, {})
    needs_box_classes: bool = False  # the batch carries each house's box classes (perception)
    # a metric of `loss` (called with key=None: deterministic) to maximise on the val split; the
    # loop then keeps the best parameters and stops early (StageConfig.val_every / patience)
    validate: Optional[str] = None
    # what prepare reads through frozen models at fixed expert poses, computed once per split before
    # training and handed to prepare as batch["cache"] (mindjax.train.cache): the pose indices of each
    # question, (ctx, n_actions (Q,)) -> (Q, K) (-1: none), and the per-frame outputs, (ctx, params, rgb)
    cache_poses: Optional[Callable] = None
    frozen_frames: Optional[Callable] = None

    def needed(self, variant: str) -> tuple[str, ...]:
        """Frozen models this stage reads for an agent variant (pacman and blindfold have no MIND)."""
        skip = () if variant == "mind" else ("vae", "imagery")
        if variant == "blindfold":
            skip += ("perception",)
        return tuple(n for n in self.needs if n not in skip)


def make_optimizer(cfg: StageConfig) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adam(cfg.lr))


def make_update(stage: Stage, ctx: StageContext):
    optimizer = make_optimizer(ctx.config)

    def update(state: TrainState, frozen: dict, batch: Any):
        key = jax.random.fold_in(state.key, state.step)
        k_prep, k_loss = jax.random.split(key)
        everything = {**frozen, **jax.lax.stop_gradient(state.params)}
        data = stage.prepare(ctx, everything, batch, k_prep, state.extra)

        def loss_fn(trained):
            return stage.loss(ctx, {**frozen, **trained}, data, state.extra, k_loss)

        (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        step = state.step + 1
        extra, more = stage.after_update(ctx, state.extra, metrics, step)
        metrics = {**metrics, **more, "loss": loss, "grad_norm": optax.global_norm(grads)}
        return state.replace(params=params, opt_state=opt_state, step=step, extra=extra), metrics

    return update, optimizer


# ----------------------------------------------------------------------------- shared helpers

def render_poses(scene, poses, camera: CameraConfig):
    """Frames at poses (B, K, 3) in houses scene (B, ...): a Frame with fields (B, K, ...)."""
    return jax.vmap(lambda s, p: jax.vmap(lambda q: render(s, q, camera))(p))(scene, poses)


def frames_at(ctx, stage: "Stage", params, batch: dict, start, length: int):
    """The stage's frozen per-frame outputs at the expert poses start .. start + length - 1 of each
    question (B, length, ...): read from the batch's cached rows of the whole path when it has them
    (`cache_poses` = every pose of the path), else rendered and encoded now."""
    if "cache" in batch:
        return jax.tree.map(lambda x: gather_steps(x, start, length), batch["cache"])
    b = batch["batch"]
    return stage.frozen_frames(ctx, params, render_poses(b.scene, gather_steps(b.poses, start, length), ctx.camera).rgb)


def gather_steps(x, start, length: int):
    """x (B, L, ...) -> (B, length, ...): x[b, start[b] + i], indices clipped to the last entry."""
    idx = jnp.clip(start[:, None] + jnp.arange(length)[None], 0, x.shape[1] - 1)
    return jnp.take_along_axis(x, idx.reshape(idx.shape + (1,) * (x.ndim - 2)), axis=1)


def n_actions(batch: Batch):
    """(B,) actions of each expert path (stop included)."""
    return jnp.sum(batch.action_mask.astype(jnp.int32), axis=1)


def masked_mean(x, mask):
    w = jnp.asarray(mask, jnp.float32)
    return jnp.sum(x * w) / jnp.maximum(jnp.sum(w), 1.0)


def cross_entropy(logits, labels):
    return -jnp.take_along_axis(jax.nn.log_softmax(logits, -1), labels[..., None].astype(jnp.int32), -1)[..., 0]
