"""Helpers shared by the model tests."""

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.actions import STOP


def numpy_params(model, seed=0):
    """Parameters of `model` with its init's shapes, drawn by NumPy (fan-in scaled; zero biases):
    a full-size forward pass without paying for Threefry on millions of weights."""
    rng = np.random.default_rng(seed)

    def draw(s):
        if len(s.shape) <= 1:
            return jnp.zeros(s.shape, s.dtype)
        return jnp.asarray(rng.normal(0, 1 / np.sqrt(np.prod(s.shape[:-1])), s.shape), s.dtype)

    return jax.tree.map(draw, jax.eval_shape(model.init, jax.random.key(0)))



def expert_plan_reference(actions, max_repeats=5):
    """NumPy: where the planner chooses and where it is forced to, for expert actions (T, B)
    carried out from an episode's start, written from the rule in words (mindjax.models.navigator):
    forced at the first step, after a stop and after `max_repeats` repeats; the planner chooses
    there and wherever the action changes. Returns (plan, forced), (T, B) bool each."""
    actions = np.asarray(actions)
    plan, forced = np.zeros(actions.shape, bool), np.zeros(actions.shape, bool)
    for b in range(actions.shape[1]):
        prev, reps = None, 0
        for t, a in enumerate(actions[:, b]):
            forced[t, b] = prev is None or prev == STOP or reps >= max_repeats
            plan[t, b] = forced[t, b] or a != prev
            reps, prev = (1 if plan[t, b] else reps + 1), a
    return plan, forced
