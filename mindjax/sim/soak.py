"""Physics soak: long random walks over many houses in one vmapped scan, and how close the body came.

    poses = soak_walk(physics, scenes, starts, actions)        # (B, T + 1, 3), jitted once per shape
    clearance = body_clearance(houses, poses)                  # (B,) NumPy, metres

The walk uses `Physics.act` only (no camera, no reward), so 100,000 actions run in
seconds. `body_clearance` is measured independently of the physics code: the 2-D
distance from the agent's centre to every box footprint that reaches into the
agent's height, in float64 NumPy. The body never entered a box when it is at least
the body radius (0.2 m) everywhere.

`benchmarks/physics_soak.py` runs the full-size soak (32 houses x 3,125 actions);
`tests/test_physics.py` a smaller one.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.scenes.config import AGENT_TOP
from mindjax.sim.physics import FORWARD, TURN_LEFT, TURN_RIGHT, Physics

SOAK_ACTIONS = np.array([FORWARD, FORWARD, FORWARD, TURN_LEFT, TURN_RIGHT])  # forward-heavy, never stop


def random_actions(rng: np.random.Generator, batch: int, steps: int) -> np.ndarray:
    """(batch, steps) int32 actions drawn uniformly from SOAK_ACTIONS (3/5 forward, no stop)."""
    return SOAK_ACTIONS[rng.integers(len(SOAK_ACTIONS), size=(batch, steps))].astype(np.int32)


def random_starts(houses, rng: np.random.Generator) -> np.ndarray:
    """(B, 3) one start pose per house: a random free navigation cell, random yaw."""
    out = []
    for h in houses:
        xy = h.free_points()
        p = xy[rng.integers(len(xy))]
        out.append([p[0], p[1], rng.uniform(-np.pi, np.pi)])
    return np.asarray(out, np.float32)


@functools.lru_cache(maxsize=None)
def _walker(physics: Physics):
    def one(model, pose, actions):
        data = physics.make_data(model, pose)

        def body(d, a):
            d = physics.act(model, d, a)
            return d, physics.pose(d)

        _, poses = jax.lax.scan(body, data, actions)
        return jnp.concatenate([data.qpos[None, :3], poses])

    @jax.jit
    def walk(scenes, starts, actions):
        model, in_axes = physics.batched_house_model(scenes)
        return jax.vmap(one, in_axes=(in_axes, 0, 0))(model, starts, actions)

    return walk


def soak_walk(physics: Physics, scenes, starts, actions) -> jax.Array:
    """Poses (B, T + 1, 3), the start included, of B agents each carrying out its T actions in its house."""
    return _walker(physics)(scenes, jnp.asarray(starts, jnp.float32), jnp.asarray(actions, jnp.int32))


def blocking_footprints(house) -> tuple[np.ndarray, np.ndarray]:
    """(centre (N, 2), half-size (N, 2)) of the house's boxes whose z range meets the agent's [0, AGENT_TOP)."""
    c, h = np.asarray(house.box_center, float), np.asarray(house.box_half, float)
    keep = (c[:, 2] - h[:, 2] < AGENT_TOP) & (c[:, 2] + h[:, 2] > 0.0)
    return c[keep, :2], h[keep, :2]


def footprint_distance(xy, center, half) -> np.ndarray:
    """(..., N) 2-D distance from points xy (..., 2) to each footprint (0 inside one)."""
    gap = np.maximum(np.abs(np.asarray(xy, float)[..., None, :] - center) - half, 0.0)
    return np.linalg.norm(gap, axis=-1)


def body_clearance(houses, poses) -> np.ndarray:
    """(B,) the smallest distance from the agent's centre to a blocking footprint over each walk."""
    poses = np.asarray(poses, float)
    out = []
    for house, walk in zip(houses, poses):
        c, h = blocking_footprints(house)
        out.append(min(footprint_distance(part[:, :2], c, h).min() for part in np.array_split(walk, max(1, len(walk) // 1024))))
    return np.asarray(out)
