"""Evaluation of trained agents.

metrics: `in_room`, `answer_rank`, `reciprocal_rank`, `episode_metrics` (pure, jittable
per-episode EmbodiedQA metrics), `aggregate` and `to_markdown` (host-side means per level),
`METRIC_NAMES`, `LEVELS`.
evaluate: `evaluate`, `load_agent`, `write_eval` (EmbodiedQA's protocol over a split's spawns).
imagery: `imagery_metrics`, `write_imagery_eval` (the world model against knowing-nothing baselines).
"""

from mindjax.eval.metrics import (
    LEVELS,
    METRIC_NAMES,
    aggregate,
    answer_rank,
    episode_metrics,
    in_room,
    reciprocal_rank,
    to_markdown,
)

__all__ = [
    "LEVELS",
    "METRIC_NAMES",
    "aggregate",
    "answer_rank",
    "episode_metrics",
    "in_room",
    "reciprocal_rank",
    "to_markdown",
]
