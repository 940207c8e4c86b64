"""A geodesic expert: primitive actions that follow the shortest path to a target.

At each step the expert looks at the points one forward move ahead in each
heading reachable by whole turns (yaw + k * 9 degrees), takes the heading whose
point is closest to the target along the navigation grid, and turns towards
it, or walks forward once it faces it; it stops within `stop_radius` of the
target. Pure JAX: it runs inside `lax.scan` beside `env.step`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.scenes.arrays import SceneArrays
from mindjax.scenes.navigation import DistanceField, cell_of, geodesic_distance
from mindjax.sim.physics import FORWARD, STOP, TURN_LEFT, TURN_RIGHT, PhysicsConfig, wrap_angle


def is_free(scene: SceneArrays, xy) -> jax.Array:
    """Is the navigation-grid cell under xy free?"""
    ij = cell_of(xy, scene.grid_origin, scene.cell_size)
    n, m = scene.free.shape[-2:]
    inside = (ij[0] >= 0) & (ij[0] < n) & (ij[1] >= 0) & (ij[1] < m)
    return inside & scene.free[jnp.clip(ij[0], 0, n - 1), jnp.clip(ij[1], 0, m - 1)]


def expert_action(scene: SceneArrays, target: DistanceField, pose, physics: PhysicsConfig = PhysicsConfig(),
                  stop_radius: float = 0.2) -> jax.Array:
    """The expert's next action (0 forward, 1 left, 2 right, 3 stop) at `pose`."""
    pose = jnp.asarray(pose, jnp.float32)
    here = geodesic_distance(target, pose[:2])
    step = jnp.float32(physics.forward_m)
    turn = jnp.deg2rad(jnp.float32(physics.turn_deg))
    n = int(round(360.0 / physics.turn_deg))
    k = jnp.arange(n) - n // 2  # turns to the left (+) or right (-)
    yaws = pose[2] + k * turn
    ahead = pose[:2] + step * jnp.stack([jnp.cos(yaws), jnp.sin(yaws)], -1)
    d = jax.vmap(lambda p: geodesic_distance(target, p))(ahead)
    d = jnp.where(jax.vmap(lambda p: is_free(scene, p))(ahead), d, jnp.inf)
    # prefer fewer turns among near-equal headings (ties within 1 cm)
    score = d + 1e-3 * jnp.abs(k)
    best = jnp.argmin(score)
    kb = k[best]
    act = jnp.where(kb == 0, FORWARD, jnp.where(kb > 0, TURN_LEFT, TURN_RIGHT))
    # near the target, or when no step ahead gets closer, stop
    done = (here <= stop_radius) | ~(d[best] < here)
    return jnp.where(done, STOP, act).astype(jnp.int32)


def viewpoint_expert_action(scene: SceneArrays, target: DistanceField, pose, target_yaw, arrived,
                            physics: PhysicsConfig = PhysicsConfig()) -> tuple[jax.Array, jax.Array]:
    """The dataset's expert: walk with `expert_action` to the target's position; once it would
    stop (`arrived`, carried between steps), turn in place to `target_yaw` and then stop.
    Returns (action, arrived)."""
    turn = float(np.deg2rad(physics.turn_deg))
    a = expert_action(scene, target, pose, physics)
    arrived = arrived | (a == STOP)
    diff = wrap_angle(target_yaw - pose[2])
    turn_a = jnp.where(jnp.abs(diff) <= turn / 2, STOP, jnp.where(diff > 0, TURN_LEFT, TURN_RIGHT))
    return jnp.where(arrived, turn_a, a).astype(jnp.int32), arrived
