"""The compiled programs of a stage: its update and its validation score, one compilation per
stage, program-relevant config and devices in a process.

    update = jitted_update(stage, ctx, devices)          # (state, frozen, batch) -> (state, terms, metrics)
    score = validation_score(stage, ctx, params, frozen, extra, val_batches)

A program is keyed by its stage and its context with the loop's fields of the stage config
(`StageConfig.LOOP_FIELDS`) at their defaults and its program inputs (`program_inputs`, the RL
reward switches) at fixed values, so that runs of the same stage and config (seeds, experiments,
budgets, the few-shot sizes, the reward ablation) reuse one compilation.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Optional

import jax
import jax.numpy as jnp

from mindjax.train.parallel import DataParallel
from mindjax.train.stage import Stage, StageContext, make_learn, make_prepare, make_update


def update_context(ctx: StageContext) -> StageContext:
    """`ctx` with the loop's fields of its stage config at their defaults: the key of the update
    (but `steps` under a decaying learning rate, whose schedule it sets)."""
    cfg = ctx.config
    loop = tuple(f for f in cfg.LOOP_FIELDS if not (f == "steps" and cfg.schedule_reads_steps))
    defaults = {f.name: f.default for f in dataclasses.fields(cfg) if f.name in loop}
    return dataclasses.replace(ctx, config=dataclasses.replace(cfg, **defaults))


@dataclasses.dataclass(frozen=True, eq=False)
class CompiledUpdate:
    """A stage's jitted update, called as `update(state, frozen, batch) -> (state, terms,
    metrics)`: `program` (jitted) takes the config's program inputs (`StageConfig.program_inputs`:
    the RL reward switches) as a fourth argument, `inputs` here, so that configs differing only
    there share its compilation. For a stage with a `prepare_config`, `prepare` is its prepare
    compiled apart (shared by the stages and configs it serves) and `program` the loss half, which
    learns from prepare's data."""

    program: Callable
    inputs: Optional[dict]
    prepare: Optional[Callable] = None

    def __call__(self, state, frozen, batch):
        if self.prepare is not None:
            batch = self.prepare(state.params, None, state.key, state.step, frozen, batch, self.inputs)
        return self.program(state, frozen, batch, self.inputs)


def jitted_update(stage: Stage, ctx: StageContext, devices: tuple) -> CompiledUpdate:
    """The update of `stage` in `ctx` on `devices` (a tuple of jax devices), compiled once per
    stage, context up to its loop fields and program inputs, and devices in a process."""
    return _update(stage, update_context(ctx), devices)


@functools.lru_cache(maxsize=32)
def _update(stage: Stage, ctx: StageContext, devices: tuple) -> CompiledUpdate:
    inputs = ctx.config.program_inputs()
    inputs = DataParallel(list(devices)).replicate(inputs) if inputs else None
    keyed = dataclasses.replace(ctx, config=ctx.config.program_key())
    # On a mesh of several devices the whole update stays one program: the rollout compiled apart
    # hung now and then on a 4-device CPU mesh (its devices waiting at two different collectives),
    # which the whole update has not done (tests/test_train_parallel.py compares the two)
    if stage.prepare_config is None or len(devices) > 1:
        return CompiledUpdate(_jitted_update(stage, keyed, devices), inputs)
    prepare_ctx = dataclasses.replace(keyed, config=stage.prepare_config(keyed.config))
    return CompiledUpdate(_jitted_learn(stage, keyed, devices), inputs,
                          _jitted_prepare(stage.prepare, prepare_ctx, devices))


@functools.lru_cache(maxsize=32)
def _jitted_prepare(prepare: Callable, ctx: StageContext, devices: tuple):
    # keyed by the prepare function and the config it reads: a2c's and reinforce's rollouts are one program
    return DataParallel(list(devices)).jit(make_prepare(prepare, ctx))


@functools.lru_cache(maxsize=32)
def _jitted_learn(stage: Stage, ctx: StageContext, devices: tuple):
    return DataParallel(list(devices)).jit(make_learn(stage, ctx)[0], donate_argnums=(0,))


@functools.lru_cache(maxsize=32)
def _jitted_update(stage: Stage, ctx: StageContext, devices: tuple):
    # keyed by the Stage itself, not its name: a Stage with another loss or prepare under the same
    # name gets its own update
    update_fn, _ = make_update(stage, ctx)
    return DataParallel(list(devices)).jit(update_fn, donate_argnums=(0,))


@functools.lru_cache(maxsize=32)
def _jitted_validation(stage: Stage, ctx: StageContext):
    """(params, frozen, extra, batch) -> (the stage's `validate` metric, valid questions) on one batch,
    deterministic (loss called with key=None)."""

    def score(params, frozen, extra, batch):
        everything = {**frozen, **params}
        data = stage.prepare(ctx, everything, extra, batch, jax.random.key(0))
        _, terms, metrics = stage.loss(ctx, everything, extra, data, None)
        n = jnp.sum(batch.questions.valid.astype(jnp.float32))
        return {**terms, **metrics}[stage.validate] * n, n

    return jax.jit(score)


def validation_score(stage: Stage, ctx: StageContext, params, frozen, extra, batches) -> float:
    """The stage's `validate` metric over every question of `batches` (a BatchSampler; one pass,
    padding excluded)."""
    fn = _jitted_validation(stage, ctx)
    total, count = 0.0, 0.0
    for i in range(len(batches)):
        t, n = jax.device_get(fn(params, frozen, extra, batches.batch_at(i)))
        total, count = total + float(t), count + float(n)
    return total / max(count, 1.0)
