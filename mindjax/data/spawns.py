"""The spawn levels T-10, T-30 and T-50: where an episode starts on a question's expert path.

    idx = spawn_index(actions, n_actions)   # (..., 3) pose indices along the path (< 0: too short)

A spawn lies T actions before the path reaches the target's position (`arrival_index`). Dataset
generation stores the spawns' poses (`mindjax.data.demonstrations`), training and evaluation start
their episodes there and name the levels by SPAWN_LEVELS.
"""

from __future__ import annotations

import jax.numpy as jnp

from mindjax.actions import FORWARD

SPAWN_T = (10, 30, 50)
SPAWN_LEVELS = tuple(f"T-{t}" for t in SPAWN_T)  # names of the spawn levels, in order


def arrival_index(actions, n_actions):
    """The index of the pose where an expert path reaches the target's position: one past its
    last forward (0 when it has none). The turns on the spot to the viewpoint's heading and the
    stop come after it. actions (..., L) padded with -1, n_actions (...) with the stop."""
    actions = jnp.asarray(actions)
    steps = jnp.arange(actions.shape[-1])
    moves = (actions == FORWARD) & (steps < jnp.asarray(n_actions)[..., None])
    return jnp.max(jnp.where(moves, steps + 1, 0), axis=-1).astype(jnp.int32)


def spawn_index(actions, n_actions):
    """(..., 3) pose indices of the T-10/30/50 spawns: T actions before the path reaches the
    target's position (`arrival_index`), negative where the path is too short. EmbodiedQA spawns
    T actions from the target *location*; counting from the stop instead would count the final
    turns on the spot, and half of the T-10 spawns would stand on the target already."""
    return arrival_index(actions, n_actions)[..., None] - jnp.asarray(SPAWN_T, jnp.int32)
