"""What a training stage is, and the one jitted update every stage shares.

A stage is one module `mindjax/train/<name>.py` that ends with `STAGE = Stage(...)`, declaring:

    config      its config class (a StageConfig subclass: steps, batch_size, lr, ... and its own fields)
    trains      the models whose parameters it updates; needs: the frozen models it reads
                (`needed(variant)`: those the variant has, `AgentConfig.models`)
    Data        a NamedTuple: what `prepare` hands `loss`
    Extra       a NamedTuple: the state it carries between updates (checkpointed with the params)
    prepare(ctx, params, extra, batch, key) -> Data          no gradient: render frames, read the
                                                             cache, encode with frozen models, roll out
    loss(ctx, params, extra, data, key) -> (total, terms, metrics)
                differentiated w.r.t. the trained models; `terms` are the named parts of `total`
                (every one is checked finite at every update), `metrics` what is only logged

plus `init_extra(ctx, params) -> Extra` and `after_update(ctx, extra, metrics, step) -> (extra,
more metrics)`. `batch` is a StageBatch: the loader's Batch of questions (houses, expert paths),
the cached rows of the stage's frozen inputs when it has them, the houses' box classes when it
asks for them. None of the functions may read the loop's fields of the config (steps, cadences,
split, questions: `StageConfig.LOOP_FIELDS`): runs differing only there share one update.
`loss` is called with key=None for validation (no dropout). The registry
(mindjax.train.registry) collects the stages; everything else (the stage list, TrainConfig, the
CLI's choices, which stage produces which model) is derived from these declarations.

`make_update` turns a stage into `update(state, frozen, batch) -> (state, terms, metrics)`,
jitted by the caller (a fourth argument, `inputs`, takes the config's `program_inputs` as values):
`make_prepare`'s half (prepare) then `make_learn`'s (value_and_grad(loss), clip, Adam,
after_update), which the loop compiles apart for a stage with a `prepare_config`; `terms` holds
the loss terms and their sum "loss". The update's randomness is `fold_in(state.key, state.step)`, so
an update depends only on the state and the batch: a resumed run replays the same updates bit
for bit.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, ClassVar, NamedTuple, Optional

import jax
import jax.numpy as jnp
import optax

from mindjax import checks
from mindjax.actions import STOP
from mindjax.data.loader import Batch
from mindjax.sim.camera import CameraConfig, render
from mindjax.train.agent import VARIANT_MODELS, Agent
from mindjax.train.checkpoint import TrainState


@dataclasses.dataclass(frozen=True)
class StageConfig:
    """The fields every stage's config has (each stage's config class adds its own), and what the
    training loop reads of a config: which fields are its own (`LOOP_FIELDS`), which a checkpoint
    may be resumed under a change of (`RESUMABLE_FIELDS`), which shape the optimizer's state
    (`OPTIMIZER_FIELDS`), the validation cadence and patience, the recovery demonstrations' share
    of an epoch. A stage config that adds a field the loop reads declares it here, by overriding
    these, not in the loop."""

    # the fields only the loop reads (how long, how often, which questions): no stage function may
    # read them, so that runs differing only there (budgets, few-shot sizes and splits) share one
    # compiled update. Not `cache`: it changes what the update is handed (cached rows in the batch)
    LOOP_FIELDS: ClassVar[tuple[str, ...]] = ("steps", "log_every", "checkpoint_every", "split", "questions")
    # the fields that do not change what a checkpoint holds: it resumes under a change of them
    # (`steps` only while no decaying learning rate reads it, `schedule_reads_steps`)
    RESUMABLE_FIELDS: ClassVar[tuple[str, ...]] = ("steps", "log_every", "checkpoint_every", "cache")
    # the fields that shape make_optimizer's state (a checkpoint's structure)
    OPTIMIZER_FIELDS: ClassVar[tuple[str, ...]] = ("lr_schedule",)

    steps: int = 200
    batch_size: int = 16
    lr: float = 1e-4
    grad_clip: float = 10.0  # global-norm clipping of the gradient
    log_every: int = 10
    checkpoint_every: int = 50
    split: str = "train"  # the questions trained on (the few-shot experiment trains on "val")
    questions: int = 0  # train on the first N questions of a fixed (seed-free) shuffle of the split; 0: all
    cache: bool = True  # stages with frozen inputs compute them once (mindjax.train.cache); False: every update
    lr_schedule: str = "constant"  # "cosine": lr decays to 0 over the stage's `steps` updates (SGDR's, no restarts)

    def __post_init__(self):
        checks.positive_int(self, "steps", "batch_size", "log_every", "checkpoint_every")
        checks.number(self, "lr", "grad_clip")
        checks.one_of(self, "split", ("train", "val", "test"))
        checks.non_negative_int(self, "questions")
        checks.boolean(self, "cache")
        checks.one_of(self, "lr_schedule", ("constant", "cosine"))

    @property
    def schedule_reads_steps(self) -> bool:
        """The learning rate decays over `steps`: the budget is part of the optimizer (of the
        update's program and of what a checkpoint may be resumed under), not only the loop's."""
        return self.lr_schedule != "constant"

    @property
    def val_every(self) -> int:
        """Updates between checks of the stage's `validate` metric on the val split (0: none)."""
        return 0

    @property
    def patience(self) -> int:
        """Stop after this many validation checks in a row without a better score (0: never)."""
        return 0

    @property
    def recovery_share(self) -> float:
        """The share of every epoch's rows that are recovery demonstrations (0: none)."""
        return 0.0

    # The values a jitted update takes as its inputs rather than as constants of its program, so
    # that configs differing only there share one compiled program (`make_update`'s `inputs`):
    # none here; the RL stages' reward switches (mindjax.train.rl).
    def program_inputs(self) -> dict:
        """{name: array}: this config's program inputs ({} when it has none)."""
        return {}

    def with_program_inputs(self, values: dict) -> "StageConfig":
        """This config with `values` (as `program_inputs` gives them; traced under jit) in their place."""
        return self

    def program_key(self) -> "StageConfig":
        """This config with its program inputs at fixed values: what the compiled update depends on."""
        return self


@dataclasses.dataclass(frozen=True)
class StageContext:
    """What a stage's functions close over (static under jit)."""

    agent: Agent
    config: StageConfig
    camera: CameraConfig
    path_length: int = 200  # the dataset's longest expert path (DataConfig.max_actions)


class StageBatch(NamedTuple):
    """One update's input: the questions and, where the stage asks for them, its cached frozen
    inputs (mindjax.train.cache: {leaf: (B, K, ...)}) and each house's box classes (perception)."""

    questions: Batch
    cache: Optional[dict] = None
    box_class: Optional[jax.Array] = None


class NoExtra(NamedTuple):
    """The state of a stage that carries none between updates."""


class Validation(NamedTuple):
    """The early-stopping record of a stage that validates (`Stage.validate`): the best val score
    so far, the update that reached it, the checks since, whether it stopped, and its parameters."""

    best: jax.Array
    best_step: jax.Array
    stale: jax.Array
    stopped: jax.Array
    params: Any

    @classmethod
    def start(cls, params) -> "Validation":
        return cls(best=jnp.float32(-1.0), best_step=jnp.int32(0), stale=jnp.int32(0), stopped=jnp.bool_(False),
                   params=jax.tree.map(jnp.copy, params))


def _no_extra(ctx, params):
    return NoExtra()


def _no_after_update(ctx, extra, metrics, step):
    return extra, {}


@dataclasses.dataclass(frozen=True)
class Stage:
    name: str
    config: type  # its StageConfig subclass
    trains: tuple[str, ...]  # models whose parameters this stage updates
    needs: tuple[str, ...]  # frozen models it reads (from earlier stages)
    prepare: Callable  # (ctx, params, extra, batch: StageBatch, key) -> Data
    loss: Callable  # (ctx, params, extra, data: Data, key) -> (total, terms, metrics)
    Data: type  # a NamedTuple: prepare's output
    key_metric: str  # shown on the progress bar
    frames: Callable[[StageContext], int]  # frames rendered (or env steps taken) per update
    Extra: type = NoExtra  # a NamedTuple: the state carried between updates
    init_from: Optional[str] = None  # the stage whose final parameters initialise `trains`
    init_extra: Callable = _no_extra  # (ctx, params) -> Extra
    after_update: Callable = _no_after_update  # (ctx, extra, metrics, step) -> (Extra, more metrics)
    needs_box_classes: bool = False  # the batch carries each house's box classes (perception)
    rolls_out: bool = False  # runs episodes: the batch carries the targets' distance fields (Batch.target_distance)
    # a metric of `loss` (called with key=None: deterministic) to maximise on the val split; the
    # loop then keeps the best parameters and stops early (the stage config's own `val_every` and
    # `patience` fields, e.g. QAStageConfig's).
    # Its Extra has a field `val`, a Validation record
    validate: Optional[str] = None
    # what prepare reads through frozen models at fixed expert poses, computed once per split before
    # training and handed to prepare as batch.cache (mindjax.train.cache): the pose indices of each
    # question, (ctx, n_actions (Q,)) -> (Q, K) (-1: none), and the per-frame outputs, (ctx, params, view)
    # of the agent's views of the frames (`Agent.view`)
    cache_poses: Optional[Callable] = None
    frozen_frames: Optional[Callable] = None
    cache_reads: Optional[tuple[str, ...]] = None  # the frozen models frozen_frames reads (None: all it is handed)
    summary: tuple[str, ...] = ()  # final metrics also written at the top of the stage's summary entry
    # the agent's sub-configs besides those of `trains` that its parameters were trained against,
    # checked when they are loaded (the imagery model predicts the codes of the VAE it had frozen)
    agrees_with: tuple[str, ...] = ()
    # (config) -> config: the fields `prepare` reads. Given, the loop (on one device; on a mesh the
    # update stays whole, mindjax.train.loop) compiles `prepare` as a program of its own, shared by
    # every stage and config for which this gives the same (the RL stages' rollout: a2c and
    # reinforce, the reward ablation), and the loss half apart; such a prepare reads no `extra`
    # (it is handed None)
    prepare_config: Optional[Callable] = None

    def __post_init__(self):
        if not (isinstance(self.config, type) and issubclass(self.config, StageConfig)):
            raise TypeError(f"Stage {self.name!r}: config must be a StageConfig subclass (got {self.config!r})")
        for what in ("Data", "Extra"):
            t = getattr(self, what)
            if not (isinstance(t, type) and issubclass(t, tuple) and hasattr(t, "_fields")):
                raise TypeError(f"Stage {self.name!r}: {what} must be a NamedTuple class (got {t!r})")
        if self.validate is not None and "val" not in self.Extra._fields:
            raise TypeError(f"Stage {self.name!r} validates: its Extra needs a field `val` (a Validation)")
        if (self.cache_poses is None) != (self.frozen_frames is None):
            raise TypeError(f"Stage {self.name!r}: cache_poses and frozen_frames go together")

    def needed(self, variant: str) -> tuple[str, ...]:
        """Frozen models this stage reads for an agent variant (pacman and blindfold have no MIND)."""
        return tuple(n for n in self.needs if n in VARIANT_MODELS[variant])


def make_optimizer(cfg: StageConfig) -> optax.GradientTransformation:
    """Adam after global-norm clipping, at `lr` throughout or, with `lr_schedule` "cosine", from
    `lr` down to 0 at update `steps` (Loshchilov & Hutter 2017): the last updates take small steps,
    so the parameters a stage hands on are less one batch's than a constant rate leaves them."""
    lr = optax.cosine_decay_schedule(cfg.lr, cfg.steps) if cfg.schedule_reads_steps else cfg.lr
    return optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adam(lr))


def _with_inputs(ctx: StageContext, inputs: Optional[dict]) -> StageContext:
    """ctx with the config's program inputs (StageConfig.program_inputs) set to `inputs`."""
    return ctx if inputs is None else dataclasses.replace(ctx, config=ctx.config.with_program_inputs(inputs))


def _keys(key, step):
    """(prepare's, loss's) keys of update `step`: fold_in(state.key, step), split."""
    return jax.random.split(jax.random.fold_in(key, step))


def make_prepare(prepare: Callable, ctx: StageContext):
    """The first half of an update: `(params, extra, key, step, frozen, batch, inputs=None) ->
    Data`, a stage's `prepare` on the frozen and (gradient-stopped) trained parameters, with the
    update's key for `prepare` (state.key, state.step) and the config's program inputs."""

    def prepare_(params, extra, key, step, frozen, batch, inputs=None):
        everything = {**frozen, **jax.lax.stop_gradient(params)}
        return prepare(_with_inputs(ctx, inputs), everything, extra, batch, _keys(key, step)[0])

    return prepare_


def make_learn(stage: Stage, ctx: StageContext):
    """The second half of an update: `(state, frozen, data, inputs=None) -> (state, terms,
    metrics)`, value_and_grad of the stage's loss on `data`, clip, Adam, after_update."""
    optimizer = make_optimizer(ctx.config)

    def learn(state: TrainState, frozen: dict, data, inputs: Optional[dict] = None):
        here = _with_inputs(ctx, inputs)
        k_loss = _keys(state.key, state.step)[1]

        def loss_fn(trained):
            total, terms, metrics = stage.loss(here, {**frozen, **trained}, state.extra, data, k_loss)
            return total, (terms, metrics)

        (total, (terms, metrics)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        step = state.step + 1
        extra, more = stage.after_update(here, state.extra, {**terms, **metrics}, step)
        terms = {**terms, "loss": total}
        metrics = {**metrics, **more, "grad_norm": optax.global_norm(grads)}
        return state.replace(params=params, opt_state=opt_state, step=step, extra=extra), terms, metrics

    return learn, optimizer


def make_update(stage: Stage, ctx: StageContext):
    """`(update, optimizer)`: update(state, frozen, batch, inputs=None) is `make_learn`'s half
    applied to `make_prepare`'s (one function, to be jitted whole; `inputs`: the config's program
    inputs in place of ctx's own)."""
    prepare = make_prepare(stage.prepare, ctx)
    learn, optimizer = make_learn(stage, ctx)

    def update(state: TrainState, frozen: dict, batch: StageBatch, inputs: Optional[dict] = None):
        data = prepare(state.params, state.extra, state.key, state.step, frozen, batch, inputs)
        return learn(state, frozen, data, inputs)

    return update, optimizer


# ----------------------------------------------------------------------------- shared helpers

def render_poses(scene, poses, camera: CameraConfig):
    """Frames at poses (B, K, 3) in houses scene (B, ...): a Frame with fields (B, K, ...)."""
    return jax.vmap(lambda s, p: jax.vmap(lambda q: render(s, q, camera))(p))(scene, poses)


def frame_on_path(ctx, questions: Batch, key):
    """One frame per question (a Frame with fields (B, 1, ...)) at a pose drawn uniformly from its
    expert path, start and end included: the frames the pretraining stages learn to see."""
    n = n_actions(questions)
    t = jax.random.randint(key, n.shape, 0, n + 1)  # a pose index in 0..n
    pose = jnp.take_along_axis(questions.poses, t[:, None, None], axis=1)  # (B, 1, 3)
    return render_poses(questions.scene, pose, ctx.camera)


def frames_at(ctx, stage: "Stage", params, batch: StageBatch, start, length: int):
    """The stage's frozen per-frame outputs at the expert poses start .. start + length - 1 of each
    question (B, length, ...): read from the batch's cached rows of the whole path when it has them
    (`cache_poses` = every pose of the path), else rendered and encoded now."""
    if batch.cache is not None:
        return jax.tree.map(lambda x: gather_steps(x, start, length), batch.cache)
    q = batch.questions
    frame = render_poses(q.scene, gather_steps(q.poses, start, length), ctx.camera)
    return stage.frozen_frames(ctx, params, ctx.agent.view(frame))


def gather_steps(x, start, length: int):
    """x (B, L, ...) -> (B, length, ...): x[b, start[b] + i], indices clipped to the last entry."""
    idx = jnp.clip(start[:, None] + jnp.arange(length)[None], 0, x.shape[1] - 1)
    return jnp.take_along_axis(x, idx.reshape(idx.shape + (1,) * (x.ndim - 2)), axis=1)


def previous_actions(actions):
    """(T, B) time-major actions -> the action before each (STOP before the first: a fresh
    navigator starts as after a stop)."""
    return jnp.concatenate([jnp.full_like(actions[:1], STOP), actions[:-1]], 0)


def n_actions(batch: Batch):
    """(B,) actions of each expert path (stop included)."""
    return jnp.sum(batch.action_mask.astype(jnp.int32), axis=1)


def masked_mean(x, mask):
    w = jnp.asarray(mask, jnp.float32)
    return jnp.sum(x * w) / jnp.maximum(jnp.sum(w), 1.0)


def cross_entropy(logits, labels):
    return -jnp.take_along_axis(jax.nn.log_softmax(logits, -1), labels[..., None].astype(jnp.int32), -1)[..., 0]
