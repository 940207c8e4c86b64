"""Physics soak: long random walks over a batch of houses, and how close the body came to a box.

    soak = make_soak(physics, steps=3125)                     # compiled once per (batch, steps)
    out = soak(scenes, starts, jax.random.key(0))             # one vmapped lax.scan, no Python per step
    summary = summarize(out)                                  # min_clearance_m, where, forward share
    walk = make_walk(physics)                                 # the same walk with the actions given

Each house of the batch walks `steps` random actions from its start pose:
forward with probability `forward_share`, otherwise a left or a right turn
(equally likely), never stop, so the agent keeps running into walls and
furniture and sliding along them. After every action the agent centre's 2-D
distance to the nearest blocking box footprint (`Physics.clearance`: boxes
that reach into the agent's height, as the contact slots pick them) is
recorded; the body (radius agent_radius) is inside a box wherever that
distance is below agent_radius. `benchmarks/soak.py` runs it at full size
(32 houses, 100,000 actions) and tests/test_physics.py at a CI size.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.actions import FORWARD, TURN_LEFT, TURN_RIGHT
from mindjax.sim.physics import Physics

FORWARD_SHARE = 0.7  # the rest is split evenly between the two turns; never stop


class SoakResult(NamedTuple):
    clearance: jax.Array  # (B, steps + 1) m, centre to nearest blocking footprint; [:, 0] is the start
    substep_clearance: jax.Array  # (B, steps) m, the least clearance over each action's substeps
    poses: jax.Array  # (B, steps + 1, 3) x, y, yaw after each action; [:, 0] is the start
    actions: jax.Array  # (B, steps) int32, the actions walked


def random_actions(key, shape, forward_share: float = FORWARD_SHARE) -> jax.Array:
    """int32 actions of `shape`: forward with probability forward_share, else turn left or right."""
    u = jax.random.uniform(key, shape)
    turn_left = forward_share + (1.0 - forward_share) / 2
    return jnp.where(u < forward_share, FORWARD, jnp.where(u < turn_left, TURN_LEFT, TURN_RIGHT)).astype(jnp.int32)


def make_walk(physics: Physics):
    """A jitted walk(scenes (B,), starts (B, 3), actions (B, T)) -> SoakResult: each house walks its
    actions from its start pose in one vmapped lax.scan of `Physics.act` (no Python per action)."""

    def one(model, pose, actions):
        data = physics.make_data(model, pose)

        def body(d, a):
            d, path = physics.act_with_path(model, d, a)
            inside = jax.vmap(lambda p: physics.clearance(model, p[:2]))(path).min()
            return d, (physics.pose(d), physics.clearance(model, d.qpos[:2]), inside)

        _, (poses, clear, inside) = jax.lax.scan(body, data, actions)
        start = physics.pose(data)
        return (jnp.concatenate([physics.clearance(model, start[:2])[None], clear]), inside,
                jnp.concatenate([start[None], poses]))

    @jax.jit
    def walk(scenes, starts, actions) -> SoakResult:
        model, in_axes = physics.batched_house_model(scenes)
        actions = jnp.asarray(actions, jnp.int32)
        clear, inside, poses = jax.vmap(one, in_axes=(in_axes, 0, 0))(model, jnp.asarray(starts, jnp.float32), actions)
        return SoakResult(clear, inside, poses, actions)

    return walk


def make_soak(physics: Physics, steps: int, forward_share: float = FORWARD_SHARE):
    """A jitted soak(scenes (B,), starts (B, 3), key) -> SoakResult of `steps` random actions per house."""
    if not isinstance(steps, int) or steps <= 0:
        raise ValueError(f"steps: must be a positive integer (got {steps!r})")
    if not 0.0 <= forward_share <= 1.0:
        raise ValueError(f"forward_share: must be in [0, 1] (got {forward_share!r})")
    walk = make_walk(physics)

    @jax.jit
    def soak(scenes, starts, key) -> SoakResult:
        return walk(scenes, starts, random_actions(key, (starts.shape[0], steps), forward_share))

    return soak


def start_poses(houses, rng: np.random.Generator) -> np.ndarray:
    """(B, 3) float32: per house a random free navigation-grid cell centre and a random yaw."""
    out = []
    for h in houses:
        xy = h.free_points()
        p = xy[rng.integers(len(xy))]
        out.append([p[0], p[1], rng.uniform(-np.pi, np.pi)])
    return np.asarray(out, np.float32)


def summarize(result: SoakResult) -> dict:
    """The soak's worst case: the minimum clearance over every house and action, and where it was."""
    clear = np.asarray(result.clearance, float)
    actions = np.asarray(result.actions)
    walked = clear[:, 1:]  # after each action (the start is a free cell, not the physics' doing)
    b, t = np.unravel_index(np.argmin(walked), walked.shape)
    return {
        "min_clearance_m": float(walked[b, t]),
        "worst_house": int(b),
        "worst_action": int(t),
        "worst_pose": [float(v) for v in np.asarray(result.poses)[b, t + 1]],
        "per_house_min_m": [float(v) for v in walked.min(axis=1)],
        # inside an action (after each substep): poses no observation is made in, for the record
        "min_substep_clearance_m": float(np.asarray(result.substep_clearance).min()),
        "actions": int(actions.size),
        "houses": int(actions.shape[0]),
        "forward_share": float(np.mean(actions == FORWARD)),
    }
