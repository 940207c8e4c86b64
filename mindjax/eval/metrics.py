"""EmbodiedQA evaluation metrics (Das et al. 2018, Sec. 6) as pure JAX functions, and their
host-side aggregation per difficulty level.

Navigation, per episode, from the geodesic distance to the target `dist[t]` after t actions:
    d_0             distance at spawn (before any action)
    d_T             distance when the episode ended (after its n actions)
    d_delta         d_0 - d_T (progress made; > 0 is closer)
    d_min           smallest distance seen at any step 0..n
    r_T, r_e        in the target room at the end / ever during steps 0..n (0/1)
    stop            the agent ended the episode itself (0/1), vs running out of actions
    episode_length  n, actions executed (stop included)
    path_length     metres the agent walked (the sum of its steps' displacements)
Navigation success (Anderson et al. 2018, "On Evaluation of Embodied Navigation Agents"), with a
success radius R (default 0.5 m, two forward steps):
    success         the agent stopped itself with d_T <= R (0/1); running out of actions is failure
    oracle_success  d_min <= R: it came within the radius at some step (0/1)
    spl             success * l / max(p, l): l is the shortest-path length from the spawn to the
                    target, the geodesic d_0 on the navigation grid (the distance the env measures
                    every step by), p the agent's `path_length`
QA, from the answerer's logits over the A answers:
    accuracy        argmax == answer (0/1)
    rank            1-based rank of the correct answer (optimistic under ties, see `answer_rank`)
    reciprocal_rank 1 / rank

The per-episode functions are jittable with static shapes (episodes padded to T actions and
masked by `n_actions`) and broadcast or vmap over houses. `aggregate` and `to_markdown` run on
the host with NumPy: plain means over *valid* episodes of each level, with the invalid ones
(e.g. a spawn whose shortest path was too short for its level) counted beside, never averaged in.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import jax.numpy as jnp
import numpy as np

from mindjax.data.spawns import SPAWN_LEVELS

METRIC_NAMES = (
    "d_0",
    "d_T",
    "d_delta",
    "d_min",
    "r_T",
    "r_e",
    "stop",
    "episode_length",
    "path_length",
    "success",
    "oracle_success",
    "spl",
    "accuracy",
    "rank",
    "reciprocal_rank",
)
# spawn distance levels: the agent starts 10, 30 or 50 actions away from the target
LEVELS = SPAWN_LEVELS
# two forward steps of 0.25 m: within it the target viewpoint's object fills the frame as it does
# from the viewpoint itself
DEFAULT_SUCCESS_RADIUS = 0.5


def check_success_radius(radius) -> float:
    """The success radius as a float, or a ValueError naming it when it is not a positive distance."""
    r = float(radius)
    if not (r > 0 and math.isfinite(r)):
        raise ValueError(f"success_radius must be a positive distance in metres (got {radius!r})")
    return r


def in_room(room_rect, room_index, xy):
    """True where `xy` lies inside room `room_index` of one house (edges included).

    room_rect  (R, 4) float, each row (x0, y0, x1, y1) with x0 <= x1, y0 <= y1
    room_index int scalar, the target room; -1 (no room) gives False everywhere
    xy         (..., 2) float positions
    returns    (...,) bool. Vmap over houses with `jax.vmap(in_room, (0, 0, 0))`.
    """
    room_index = jnp.asarray(room_index)
    x0, y0, x1, y1 = room_rect[jnp.maximum(room_index, 0)]
    x, y = xy[..., 0], xy[..., 1]
    inside = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
    return inside & (room_index >= 0)


def answer_rank(logits, answer):
    """1-based rank of the correct answer among `logits` (rank 1 = highest logit).

    logits (..., A) float, answer (...) int in [0, A). returns (...) int32.
    Ties are ranked optimistically: rank = 1 + number of logits *strictly* greater than the
    correct one (scipy's `rankdata(-logits, method="min")`). So rank 1 does not imply
    `accuracy` when the correct answer ties for the top and argmax picks another.
    """
    correct = jnp.take_along_axis(logits, jnp.asarray(answer)[..., None], axis=-1)
    return (jnp.sum(logits > correct, axis=-1) + 1).astype(jnp.int32)


def reciprocal_rank(logits, answer):
    """1 / `answer_rank(logits, answer)`: (..., A), (...) -> (...) float32."""
    return 1.0 / answer_rank(logits, answer).astype(jnp.float32)


def episode_metrics(dist, n_actions, stopped, in_target_room, logits, answer, xy,
                    success_radius: float = DEFAULT_SUCCESS_RADIUS):
    """Per-episode EmbodiedQA and success metrics of N padded episodes of at most T actions.

    dist            (N, T+1) float geodesic distance to the target; index t = after t actions
                    (0 = spawn). Entries after index n_actions are ignored.
    n_actions       (N,) int, actions executed (stop included), 0 <= n <= T (clipped)
    stopped         (N,) bool, the agent ended the episode with its own stop
    in_target_room  (N, T+1) bool, inside the target room at each step (same indexing)
    logits          (N, A) float answer logits, answer (N,) int the correct answer
    xy              (N, T+1, 2) float the agent's position at each step (same indexing)
    success_radius  metres (a Python float: part of the compiled program)
    returns         {name: (N,) float32} for every name of METRIC_NAMES (under jit, JAX
                    returns the dict with sorted keys; iterate METRIC_NAMES for the order)
    """
    dist = jnp.asarray(dist, jnp.float32)
    steps = dist.shape[-1]
    n = jnp.clip(jnp.asarray(n_actions, jnp.int32), 0, steps - 1)
    alive = jnp.arange(steps) <= n[:, None]  # (N, T+1): steps 0..n of each episode
    room = jnp.asarray(in_target_room, bool)
    xy = jnp.asarray(xy, jnp.float32)
    moved = jnp.linalg.norm(xy[:, 1:] - xy[:, :-1], axis=-1)  # (N, T): the step into index t + 1
    return summary_metrics(
        d_0=dist[:, 0], d_T=jnp.take_along_axis(dist, n[:, None], axis=1)[:, 0],
        d_min=jnp.min(jnp.where(alive, dist, jnp.inf), axis=1), n_actions=n, stopped=stopped,
        r_T=jnp.take_along_axis(room, n[:, None], axis=1)[:, 0], r_e=jnp.any(room & alive, axis=1),
        path_length=jnp.sum(jnp.where(alive[:, 1:], moved, 0.0), axis=1), logits=logits, answer=answer,
        success_radius=success_radius)


def summary_metrics(d_0, d_T, d_min, n_actions, stopped, r_T, r_e, path_length, logits, answer,
                    success_radius: float = DEFAULT_SUCCESS_RADIUS):
    """`episode_metrics` from what an episode leaves once it has ended (each (N,), logits (N, A)):
    for a loop that keeps running sums instead of whole trajectories (`mindjax.eval.stream`)."""
    f = lambda a: jnp.asarray(a).astype(jnp.float32)  # noqa: E731
    d_0, d_T, d_min, path = f(d_0), f(d_T), f(d_min), f(path_length)
    rank = answer_rank(logits, answer).astype(jnp.float32)
    success = jnp.asarray(stopped, bool) & (d_T <= success_radius)
    # l / max(p, l), 1 where both are 0 (a spawn on the target that stops at once)
    longest = jnp.maximum(path, d_0)
    ratio = jnp.where(longest > 0, d_0 / jnp.maximum(longest, 1e-12), 1.0)
    return {
        "d_0": d_0,
        "d_T": d_T,
        "d_delta": d_0 - d_T,
        "d_min": d_min,
        "r_T": f(r_T),
        "r_e": f(r_e),
        "stop": f(stopped),
        "episode_length": f(n_actions),
        "path_length": path,
        "success": f(success),
        "oracle_success": f(d_min <= success_radius),
        "spl": jnp.where(success, ratio, 0.0),
        "accuracy": f(jnp.argmax(logits, axis=-1) == answer),
        "rank": rank,
        "reciprocal_rank": 1.0 / rank,
    }


def aggregate(per_episode: Mapping[str, object], level, valid) -> dict:
    """Host-side means of per-episode metrics, per level and over all episodes.

    per_episode {metric: (N,) array}, e.g. the output of `episode_metrics`
    level       (N,) int in {0, 1, 2}, an index into LEVELS
    valid       (N,) bool; invalid episodes are counted ("n_invalid") but never averaged in
    returns     {level name or "all": {metric: float mean over the valid episodes, or None
                when there are none, "n": int valid count, "n_invalid": int}}
    """
    level = np.asarray(level).astype(np.int64).reshape(-1)
    valid = np.asarray(valid).astype(bool).reshape(-1)
    values = {k: np.asarray(v, np.float64).reshape(-1) for k, v in per_episode.items()}
    for k, v in {"valid": valid, **values}.items():
        if v.shape != level.shape:
            raise ValueError(f"aggregate: {k} has shape {v.shape}, level has {level.shape}")
    if np.any((level < 0) | (level >= len(LEVELS))):
        raise ValueError(f"aggregate: level must index LEVELS {LEVELS} (got {np.unique(level)})")
    groups = {name: level == i for i, name in enumerate(LEVELS)}
    groups["all"] = np.ones_like(valid)
    out = {}
    for name, members in groups.items():
        use = members & valid
        row = {k: (float(v[use].mean()) if use.any() else None) for k, v in values.items()}
        row["n"] = int(use.sum())
        row["n_invalid"] = int((members & ~valid).sum())
        out[name] = row
    return out


def accuracy_by_type(accuracy, question_type, level, valid, chance: Mapping[str, float],
                     types: Sequence[str]) -> dict:
    """Host-side QA accuracy per question type, per level and over all episodes.

    accuracy (N,) 0/1, question_type (N,) int into `types`, level (N,) int into LEVELS, valid (N,)
    bool; chance {type: 1/k} (the dataset's definition, `mindjax data stats`). Returns
    {level name or "all": {type: {"accuracy": mean over valid episodes or None, "chance", "n"}}}."""
    acc = np.asarray(accuracy, np.float64).reshape(-1)
    qt = np.asarray(question_type).astype(np.int64).reshape(-1)
    level = np.asarray(level).astype(np.int64).reshape(-1)
    valid = np.asarray(valid).astype(bool).reshape(-1)
    groups = {name: level == i for i, name in enumerate(LEVELS)}
    groups["all"] = np.ones_like(valid)
    out = {}
    for name, members in groups.items():
        row = {}
        for i, t in enumerate(types):
            use = members & valid & (qt == i)
            row[t] = {"accuracy": float(acc[use].mean()) if use.any() else None, "chance": chance.get(t),
                      "n": int(use.sum())}
        out[name] = row
    return out


def by_type_markdown(by_type: Mapping[str, Mapping]) -> str:
    """A Markdown table of `accuracy_by_type`'s output: one row per level, accuracy (chance) per type."""
    types = list(next(iter(by_type.values()))) if by_type else []
    lines = ["| level | " + " | ".join(f"{t} (chance)" for t in types) + " |", "|---" * (len(types) + 1) + "|"]
    for name in (*LEVELS, "all"):
        if name in by_type:
            cells = [f"{_fmt(by_type[name][t]['accuracy'])} ({_fmt(by_type[name][t]['chance'])}, n={by_type[name][t]['n']})"
                     for t in types]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return f"{v:.3f}"


def to_markdown(aggregated: Mapping[str, Mapping], metrics: Sequence[str] = METRIC_NAMES) -> str:
    """A Markdown table of `aggregate`'s output: one row per level (T-10, T-30, T-50, all),
    columns n, n_invalid, then `metrics` formatted with 3 decimals ("–" for None or missing)."""
    cols = ("n", "n_invalid", *metrics)
    lines = ["| level | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for name in (*LEVELS, "all"):
        row = aggregated.get(name, {})
        cells = [str(row.get("n", 0)), str(row.get("n_invalid", 0))]
        cells += [_fmt(row.get(m)) for m in metrics]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
