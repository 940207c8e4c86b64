"""The agent's primitive actions, in one place: forward 0.25 m, turn 9 degrees left or right, stop.

    from mindjax.actions import Action, STOP
    Action.FORWARD == 0; Action(3).name == "STOP"; ACTION_NAMES[a] == "turn_left"

`Action` is an IntEnum (jumanji's style) for code that names actions; the module-level ints are
the same ids for array code (`jnp.where(done, STOP, a)`: JAX takes plain Python ints, not enum
members). The simulator (`mindjax.sim.physics`) carries them out, the navigator
(`mindjax.models.navigator`) chooses among them, and this module imports neither.
"""

from __future__ import annotations

import enum

import numpy as np

from mindjax.checks import is_concrete


class Action(enum.IntEnum):
    FORWARD = 0
    TURN_LEFT = 1
    TURN_RIGHT = 2
    STOP = 3


FORWARD, TURN_LEFT, TURN_RIGHT, STOP = (int(a) for a in Action)
NUM_ACTIONS = len(Action)
ACTION_NAMES = tuple(a.name.lower() for a in Action)


def check_action(action) -> None:
    """Raise a ValueError for action ids outside 0..NUM_ACTIONS - 1 (only for concrete values:
    under jit an id cannot be checked: `mindjax.sim.env` carries an unknown id out as stop and
    flags it in `info["invalid_action"]`)."""
    if is_concrete(action):
        a = np.asarray(action)
        if not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"action must be an integer id in 0..{NUM_ACTIONS - 1} (got dtype {a.dtype})")
        bad = a[(a < 0) | (a >= NUM_ACTIONS)]
        if bad.size:
            raise ValueError(f"action id {bad.ravel()[0]} outside 0..{NUM_ACTIONS - 1} ({', '.join(ACTION_NAMES)})")
