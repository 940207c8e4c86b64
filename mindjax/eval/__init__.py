"""Evaluation of trained agents.

metrics: `in_room`, `answer_rank`, `reciprocal_rank`, `episode_metrics` (pure, jittable
per-episode EmbodiedQA metrics), `aggregate` and `to_markdown` (host-side means per level),
`METRIC_NAMES`, `LEVELS`.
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
