"""Stage `bc`: behaviour cloning of the planner and controller on expert demonstrations, with
the paper's distance curriculum.

Curriculum (paper Sec. 4.4, after EmbodiedQA): the agent first imitates the last
`curriculum_start` (5) actions of each expert path; once that distance is mastered it backs off
`curriculum_step` (5) more actions, and so on until the full path. *Mastered* means: the
teacher-forced greedy action accuracy (the fraction of the segment's primitive actions the
navigator would itself have taken, controller decisions included), averaged over the
`check_every` updates since the last check, is at least `master_accuracy`. The level is part of
the checkpointed state and is logged as `curriculum_level` (actions from the target).
With `level_patience` > 0, a level held for that many checks advances anyway, as
EmbodiedQA's fixed schedule does: the teacher-forced accuracy of the last actions before a stop
has a ceiling (when to stop turning is ambiguous from one 64x64 frame), so a strict threshold
can hold a short run at the first level forever. Logged as `curriculum_forced`.
With `plateau_checks` > 0, a level also advances once it has stopped improving: its check
accuracy has not passed the level's best by `plateau_delta` for that many checks (the navigator
has learned what it can of that distance; the threshold is no longer needed to be reachable).
Logged as `curriculum_plateau`.

Segments start where the agent would be spawned: at an expert pose d actions before the path
reaches the target's position (`mindjax.data.spawns.arrival_index`, as evaluation counts its
T-10/30/50 spawns), with a fresh navigator state, and run through the final turns on the spot to
the stop, so every update's loss covers the final approach and the stop at every level. With
`spawn` "uniform" (the default) d is drawn uniformly from 1 .. level for each path, so short and
long spawns are both trained from a fresh state, as evaluation spawns them (T-10, T-30, T-50 with
no history); with "level" d = level (EmbodiedQA's "last k actions"). d is capped by the path's
length and so that the segment, final turns included, fits `window` (the static segment length,
50 by default). With `count_from` "stop" d counts back from the stop instead: then some segments
start fresh inside the final turns on the spot, where no evaluation spawn ever lies, which teaches
the navigator to turn on the spot and stop from a fresh start (docs/log.md). EmbodiedQA instead teacher-forces the whole
history of the path before the segment, and warms its planner up along the expert path at
evaluation; here evaluation spawns the agent fresh, and BC trains what evaluation asks.
`stop_recall` logs how often the navigator itself would stop where the expert stops.

With `recovery_share` > 0, the split's recovery demonstrations (dataset format 5,
`mindjax.data.generate`) are segments' paths too, that share of every epoch's rows (a subset of
them drawn afresh each epoch; 0.5 is about every row once, with one per question):
the expert's way back and stop from a random pose near the target (0.25-3 m, any heading), the
states a cloned navigator reaches once it walks past or turns away there, which the expert's own
paths never show (DART's point, Laskey et al. 2017: noise-injected demonstrations; these widen
the states directly instead).

The planner is supervised at its steps (cross-entropy with the expert action), the controller
where it is asked (continue = the expert repeats the action). Both losses use *inflection
weighting* (Wijmans et al., CVPR 2019): a step whose expert action differs from the previous one
(the segment's first step, every turn that starts or ends a run, the stop) weighs
`inflection_weight`, every other step 1, and each loss is the weighted mean over its steps.

A navigator with auxiliary heads (`NavigatorConfig.aux_heads`) adds their losses on the same
segments, weighted `aux_weight` (mindjax.train.aux_objectives: the actions left to the arrival,
whether the stop is near), so that the planner's state is shaped to hold them; dagger's bc term
adds them too. Without heads nothing of this is computed."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mindjax import checks
from mindjax.actions import STOP
from mindjax.data.spawns import arrival_index
from mindjax.train import aux_objectives
from mindjax.train.cache import path_poses
from mindjax.train.stage import (
    Stage, StageConfig, cross_entropy, frames_at, gather_steps, masked_mean, n_actions, previous_actions,
)


@dataclasses.dataclass(frozen=True)
class SegmentConfig(StageConfig):
    """The expert segments a stage imitates: bc's, and dagger's bc term."""

    window: int = 50  # actions per segment (static shape): the longest segment, final turns and stop included
    spawn: str = "uniform"  # a segment's fresh start: "uniform" in 1 .. level actions before `count_from`, or "level"
    count_from: str = "arrival"  # d counts back from the path's "arrival" at the target's position (as evaluation's spawns) or its "stop"
    inflection_weight: float = 3.2  # loss weight of steps where the expert's action changes (1: off); Wijmans et al.
    aux_weight: float = 1.0  # weight of the auxiliary heads' losses (read only when NavigatorConfig.aux_heads names some)

    def __post_init__(self):
        super().__post_init__()
        checks.positive_int(self, "window")
        checks.one_of(self, "spawn", ("uniform", "level"))
        checks.one_of(self, "count_from", ("arrival", "stop"))
        checks.number(self, "inflection_weight")
        checks.number(self, "aux_weight", allow_zero=True)


@dataclasses.dataclass(frozen=True)
class BCStageConfig(SegmentConfig):
    lr: float = 1e-3
    curriculum_start: int = 5  # actions from the target at the first level
    curriculum_step: int = 5  # back off this many more actions once a level is mastered
    master_accuracy: float = 0.9  # mastered: teacher-forced greedy action accuracy over a check window
    check_every: int = 20  # updates per mastery check (the accuracy is averaged over them)
    level_patience: int = 0  # > 0: a level held for this many checks advances anyway (0: mastery only)
    plateau_checks: int = 0  # > 0: a level whose check accuracy has not improved for this many checks advances
    plateau_delta: float = 0.01  # the gain over the level's best check accuracy that counts as improving
    recovery_share: float = 0.5  # share of each epoch's rows that are recovery demonstrations (format 5; 0: none)

    def __post_init__(self):
        super().__post_init__()
        checks.positive_int(self, "curriculum_start", "curriculum_step", "check_every")
        checks.non_negative_int(self, "level_patience", "plateau_checks")
        checks.number(self, "plateau_delta", allow_zero=True)
        if not 0 < self.master_accuracy <= 1:
            checks.bad(self, "master_accuracy", "must lie in (0, 1]")
        checks.number(self, "recovery_share", allow_zero=True)
        if not self.recovery_share < 1:
            checks.bad(self, "recovery_share", "must lie in [0, 1) (0.5: all of them, one per question)")


class Data(NamedTuple):  # time-major (W, B, ...) segments
    feats: jax.Array  # (W, B, ...) the navigator's frame features
    minds: jax.Array  # (W, B, H) the imagery LSTM's state after each step (zeros without MIND)
    actions: jax.Array  # (W, B) the expert's actions
    mask: jax.Array  # (W, B) the step lies on the segment
    tokens: jax.Array  # (B, Lq)
    token_mask: jax.Array  # (B, Lq)
    aux_targets: dict  # {head: (W, B)} of the navigator's auxiliary heads ({} without: no leaves)


class Extra(NamedTuple):
    """The curriculum (checkpointed): the level, the accuracy window since the last check, the
    checks held at this level, the level's best check accuracy and the checks since it improved."""

    level: jax.Array
    acc_sum: jax.Array
    acc_count: jax.Array
    checks: jax.Array
    best: jax.Array
    stale: jax.Array

    @staticmethod
    def at(level) -> "Extra":
        """A fresh curriculum state at `level`."""
        return Extra(level=jnp.int32(level), acc_sum=jnp.float32(0.0), acc_count=jnp.int32(0), checks=jnp.int32(0),
                     best=jnp.float32(-1.0), stale=jnp.int32(0))


def init_extra(ctx, params):
    return Extra.at(ctx.config.curriculum_start)


def curriculum_update(extra, accuracy, step, config, max_level: int):
    """Fold one update's accuracy into the window; at every `check_every`-th step, back off
    `curriculum_step` actions if the window's mean accuracy reaches `master_accuracy` (or, with
    `level_patience` > 0, once the level has been held for that many checks; or, with
    `plateau_checks` > 0, once its check accuracy has not improved on the level's best by
    `plateau_delta` for that many checks). Returns (extra, mastered, forced), where `forced`
    holds for patience and plateau alike (`after_update` logs the plateau's apart)."""
    new, mastered, forced, _ = _curriculum_step(extra, accuracy, step, config, max_level)
    return new, mastered, forced


def _curriculum_step(extra, accuracy, step, config, max_level: int):
    s = extra.acc_sum + accuracy
    c = extra.acc_count + 1
    check = (step % config.check_every) == 0
    acc = s / jnp.maximum(c, 1)
    mastered = check & (acc >= config.master_accuracy)
    held = extra.checks + check.astype(jnp.int32)
    patience = check & ~mastered & (config.level_patience > 0) & (held >= config.level_patience)
    improved = acc >= extra.best + config.plateau_delta
    stale = jnp.where(check, jnp.where(improved, 0, extra.stale + 1), extra.stale)
    best = jnp.where(check & improved, acc, extra.best)
    plateau = check & ~mastered & ~patience & (config.plateau_checks > 0) & (stale >= config.plateau_checks)
    forced = patience | plateau
    up = mastered | forced
    level = jnp.where(up, jnp.minimum(extra.level + config.curriculum_step, max_level), extra.level)
    new = Extra(level=level.astype(jnp.int32), acc_sum=jnp.where(check, 0.0, s).astype(jnp.float32),
                acc_count=jnp.where(check, 0, c).astype(jnp.int32), checks=jnp.where(up, 0, held).astype(jnp.int32),
                best=jnp.where(up, -1.0, best).astype(jnp.float32), stale=jnp.where(up, 0, stale).astype(jnp.int32))
    return new, mastered, forced, plateau


def prepare(ctx, params, extra, batch, key):
    agent, cfg = ctx.agent, ctx.config
    b = batch.questions
    W = cfg.window
    n = n_actions(b)
    # the final turns on the spot and the stop, after the arrival (none counted from the stop)
    tail = n - arrival_index(b.actions, n) if cfg.count_from == "arrival" else jnp.zeros_like(n)
    top = jnp.maximum(jnp.minimum(jnp.minimum(extra.level, n - tail), W - tail), 1)
    if cfg.spawn == "uniform":
        d = jax.random.randint(key, n.shape, 1, top + 1)
    else:
        d = top
    start = n - jnp.minimum(jnp.minimum(tail + d, n), W)
    aux_targets = aux_objectives.segment_targets(agent.config.navigator.aux_heads, b.actions, n, start, W)
    actions = gather_steps(b.actions, start, W)
    t = start[:, None] + jnp.arange(W)[None]
    mask = (t < n[:, None]) & b.valid[:, None]
    tm = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731  time-major
    if agent.config.variant == "blindfold":
        frames = {"feats": agent.blind_features(start.shape + (W,))}  # nothing to render
    else:
        frames = frames_at(ctx, STAGE, params, batch, start, W)
    actions, mask, feats = tm(actions), tm(mask), tm(frames["feats"])
    if agent.config.uses_mind:
        minds = agent.imagery_states(params, tm(frames["codes"]), actions)
    else:
        minds = jnp.zeros(actions.shape + (agent.config.imagery.hidden,), jnp.float32)
    return Data(feats=feats, minds=minds, actions=actions, mask=mask, tokens=b.tokens, token_mask=b.token_mask,
                aux_targets=aux_targets)


def inflection_weights(actions, weight):
    """(T, B) loss weights: `weight` where the expert's action differs from the previous one (the
    first step included), 1 elsewhere."""
    prev = previous_actions(actions)
    return jnp.where((actions != prev) | (jnp.arange(actions.shape[0]) == 0)[:, None], jnp.float32(weight), 1.0)


def loss(ctx, params, extra, data, key):
    agent = ctx.agent
    q = agent.encode_question(params, data.tokens, data.token_mask)
    # the expert's actions teacher-force the policy's own step: it says where the planner chose
    heads = agent.config.navigator.aux_heads
    if heads:
        rep, hidden = agent.replay(params["navigator"], q, data.feats, data.minds, data.actions, with_hidden=True)
    else:
        rep = agent.replay(params["navigator"], q, data.feats, data.minds, data.actions)
    a, mask = data.actions, data.mask
    planned, asked = rep.planned & mask, ~rep.forced & mask
    w = inflection_weights(a, ctx.config.inflection_weight)
    planner_ce = masked_mean(cross_entropy(rep.planner_logits, a), planned * w)
    controller_ce = masked_mean(cross_entropy(rep.controller_logits, (~planned).astype(jnp.int32)), asked * w)
    # what the navigator itself would do at each step, given the expert's history
    prev = previous_actions(a)
    keeps = asked & (jnp.argmax(rep.controller_logits, -1) == 1)
    greedy = jnp.where(keeps, prev, jnp.argmax(rep.planner_logits, -1))
    acc = masked_mean((greedy == a).astype(jnp.float32), mask)
    terms = {"planner_ce": planner_ce, "controller_ce": controller_ce}
    metrics = {"action_accuracy": acc,
               "planner_accuracy": masked_mean((jnp.argmax(rep.planner_logits, -1) == a).astype(jnp.float32), planned),
               "stop_recall": masked_mean((greedy == STOP).astype(jnp.float32), mask & (a == STOP))}
    total = planner_ce + controller_ce
    if heads:
        aux_terms, aux_metrics = aux_objectives.aux_losses(agent.navigator, params["navigator"], hidden,
                                                           data.aux_targets, planned)
        terms.update(aux_terms)
        metrics.update(aux_metrics)
        total = total + ctx.config.aux_weight * aux_objectives.total(aux_terms)
    return total, terms, metrics


def frozen_frames(ctx, params, view):
    """What the navigator reads of a frame: the perception features and, for MIND, the VAE code."""
    agent = ctx.agent
    out = {"feats": agent.features(params, view)}
    if agent.config.uses_mind:
        out["codes"] = agent.code(params, view)
    return out


def after_update(ctx, extra, metrics, step):
    new, mastered, forced, plateau = _curriculum_step(extra, metrics["action_accuracy"], step, ctx.config,
                                                      ctx.path_length)
    return new, {"curriculum_level": new.level, "mastered": mastered.astype(jnp.float32),
                 "curriculum_forced": forced.astype(jnp.float32), "curriculum_plateau": plateau.astype(jnp.float32)}


STAGE = Stage(name="bc", config=BCStageConfig, trains=("navigator", "question"), needs=("perception", "vae", "imagery"),
              prepare=prepare, loss=loss, Data=Data, Extra=Extra, key_metric="action_accuracy",
              frames=lambda ctx: ctx.config.batch_size * ctx.config.window, init_extra=init_extra,
              after_update=after_update, cache_poses=path_poses, frozen_frames=frozen_frames,
              cache_reads=("perception", "vae"),
              summary=("curriculum_level",))
