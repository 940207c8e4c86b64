"""Auxiliary objectives on the navigator's state (`NavigatorConfig.aux_heads`), trained by bc.

    targets = segment_targets(heads, actions, n, start, window)      # {head: (W, B) float32}
    terms, metrics = aux_losses(navigator, nav_params, hidden, targets, steps)

The targets come from an expert segment alone: the path's actions, their number and the pose
index where the segment starts (`mindjax.train.bc.prepare`), so no dataset field is needed. Step
i of a segment stands at pose start + i, before it carries out that pose's action:

- "progress": the actions left to the path's arrival at the target's position
  (`mindjax.data.spawns.arrival_index`), over PROGRESS_SCALE; 0 from the arrival on, through the
  final turns on the spot and the stop. Not clipped: a longer segment regresses values above 1.
  A fraction of the whole path would need the path's length from its original start, which a
  navigator spawned fresh part-way along it cannot know.
- "stop_near": 1 where the expert stops within the next STOP_NEAR actions (this one included).

Each head is supervised at the planner's steps only (`steps`): there the planner has just read
the frame and its state is the one the step's update gave, while between planner steps the
state is held as the targets move on. Losses: the squared error for "progress" (logged with its
R^2 over the batch, which no head reading a constant can raise above 0), the binary
cross-entropy of the logit for "stop_near" (logged with its accuracy, beside the share of
positives that a constant guess would match).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from mindjax.data.spawns import SPAWN_T, arrival_index
from mindjax.train.stage import masked_mean

PROGRESS_SCALE = min(SPAWN_T)  # actions: 1 at a T-10 spawn, 5 at T-50; a squared error of the size of the cross-entropies
STOP_NEAR = 5  # actions: the horizon of "stop_near" (one planner action's most repeats)


def segment_targets(heads, actions, n, start, window: int) -> dict:
    """{head: (window, B) float32} time-major targets of `heads` for segments of `window` steps
    starting at pose index `start` (B,) of paths `actions` (B, L) (padded with -1) of `n` (B,)
    actions, the stop included. Steps past the stop get values too; the segment's mask drops them."""
    t = start[:, None] + jnp.arange(window)[None]  # (B, W): each step's pose index on the path
    out = {}
    if "progress" in heads:
        out["progress"] = jnp.maximum(arrival_index(actions, n)[:, None] - t, 0) / PROGRESS_SCALE
    if "stop_near" in heads:
        out["stop_near"] = n[:, None] - t <= STOP_NEAR
    return {k: jnp.swapaxes(v, 0, 1).astype(jnp.float32) for k, v in out.items()}


def _progress(pred, y, steps):
    mse = masked_mean((pred - y) ** 2, steps)
    var = masked_mean((y - masked_mean(y, steps)) ** 2, steps)
    r2 = jnp.where(var > 0, 1.0 - mse / jnp.where(var > 0, var, 1.0), 0.0)
    return {"aux_progress_mse": mse}, {"aux_progress_r2": r2}


def _stop_near(logit, y, steps):
    bce = masked_mean(optax.sigmoid_binary_cross_entropy(logit, y), steps)
    acc = masked_mean(((logit > 0) == (y > 0.5)).astype(jnp.float32), steps)
    # the share of positives: what accuracy and cross-entropy a constant guess would reach
    return {"aux_stop_near_bce": bce}, {"aux_stop_near_accuracy": acc, "aux_stop_near_rate": masked_mean(y, steps)}


_LOSSES = {"progress": _progress, "stop_near": _stop_near}


def aux_losses(navigator, nav_params, hidden, targets: dict, steps) -> tuple[dict, dict]:
    """(terms, metrics) of the auxiliary heads: each head's loss (a term of bc's total) and its
    logged measure, over the (T, B) `steps` where it is supervised; planner hidden states
    `hidden` (T, B, hidden) as `Agent.replay(..., with_hidden=True)` gives them."""
    preds = navigator.aux_predictions(nav_params, hidden)
    terms, metrics = {}, {}
    for name, y in targets.items():
        t, m = _LOSSES[name](preds[name], y, steps)
        terms.update(t)
        metrics.update(m)
    return terms, metrics


def total(terms: dict) -> jax.Array:
    """The sum of the auxiliary terms (0. without heads)."""
    return sum(terms.values(), jnp.float32(0.0))
