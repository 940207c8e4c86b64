"""The corrective walker (`mindjax.sim.expert.corrective_action`), DAgger's label at any pose: on a
hand-made corridor its actions are the obvious ones (forward along the corridor, the shorter turn
back to it, the viewpoint's heading and the stop at the target), and in a generated house, carried
out by the env's physics from random poses, it reaches every target and stops there."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mindjax.actions import FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from mindjax.scenes import DEFAULT_MAX_BOXES, generate_house
from mindjax.scenes.navigation import distance_field, geodesic_distance
from mindjax.sim import CameraConfig, EnvConfig, EQAEnv
from mindjax.sim.env import make_episode
from mindjax.sim.expert import corrective_action
from mindjax.sim.physics import PhysicsConfig

TURN = np.deg2rad(PhysicsConfig().turn_deg)
_act = jax.jit(jax.vmap(corrective_action, in_axes=(None, None, None, 0)))


@pytest.fixture(scope="module")
def house():
    h = generate_house(3)
    return h, h.to_arrays(DEFAULT_MAX_BOXES)


def _corridor(scene):
    """The house's grid replaced by a straight corridor 1 m wide (x 2-8 m, y 2-3 m), no boxes."""
    n, m = scene.free.shape
    o, c = np.asarray(scene.grid_origin), float(scene.cell_size)
    X, Y = np.meshgrid(o[0] + (np.arange(n) + 0.5) * c, o[1] + (np.arange(m) + 0.5) * c, indexing="ij")
    free = (X > 2) & (X < 8) & (Y > 2) & (Y < 3)
    return dataclasses.replace(scene, free=jnp.asarray(free), box_mask=jnp.zeros_like(scene.box_mask))


def test_corridor_actions(house):
    scene = _corridor(house[1])
    target, target_yaw = jnp.array([7.0, 2.5]), jnp.float32(np.pi / 2)
    df = distance_field(scene.free, scene.grid_origin, scene.cell_size, target)
    poses = jnp.array([
        (3.0, 2.5, 0.0),  # facing the target down the corridor
        (3.0, 2.5, 2 * TURN),  # 18 degrees off: still walks (straight runs)
        (3.0, 2.5, 10 * TURN),  # facing the wall on the left: turns right, back to the axis
        (3.0, 2.5, -10 * TURN),  # facing the wall on the right: turns left
        (3.0, 2.5, 21 * TURN),  # facing away, just past half a turn to the left: left is shorter
        (7.0, 2.5, 0.0),  # at the target, heading 90 degrees right of the viewpoint's: turn left
        (7.0, 2.5, np.pi),  # 90 degrees left of it: turn right
        (7.0, 2.5, np.pi / 2 + 0.4 * TURN),  # within half a turn of it: stop
    ], jnp.float32)
    got = np.asarray(_act(scene.free, df, target_yaw, poses)).tolist()
    assert got == [FORWARD, FORWARD, TURN_RIGHT, TURN_LEFT, TURN_LEFT, TURN_LEFT, TURN_RIGHT, STOP], got


def test_walker_reaches_every_target_in_the_physics(house):
    """From 8 random free poses 2-5 m from random targets, the env carrying out the walker's action
    at each step: every episode stops within 0.15 m of its target, at its heading, in no more
    actions than twice the geodesic distance in forwards plus a full turn and a half."""
    h, scene = house
    pts = h.free_points()
    rng = np.random.default_rng(0)
    idx = rng.integers(len(pts), size=(200, 2))
    idx = idx[np.abs(np.linalg.norm(pts[idx[:, 0]] - pts[idx[:, 1]], axis=1) - 3.5) < 1.5][:8]
    starts = jnp.asarray(np.c_[pts[idx[:, 0]], (rng.integers(40, size=8) - 20) * TURN], jnp.float32)
    targets = jnp.asarray(np.c_[pts[idx[:, 1]], (rng.integers(40, size=8) - 20) * TURN], jnp.float32)
    env = EQAEnv(EnvConfig(camera=CameraConfig(width=8, height=8), max_actions=150))

    @jax.jit
    def walk(s, t):
        st = env.reset(jax.random.key(0), scene, make_episode(scene, s, t[:2]))

        def body(st, _):
            a = jnp.where(st.done, STOP, corrective_action(scene.free, st.target, t[2], st.pose))
            nxt = env.transition(st, a)
            return jax.tree_util.tree_map(lambda o, n: jnp.where(st.done, o, n), st, nxt), a

        end, acts = jax.lax.scan(body, st, None, length=150)
        return end.pose, end.done, jnp.sum(acts != STOP), geodesic_distance(end.target, s[:2])

    for i in range(8):
        pose, done, n, d0 = jax.device_get(walk(starts[i], targets[i]))
        assert done, i
        assert np.linalg.norm(pose[:2] - np.asarray(targets[i, :2])) < 0.15, (i, pose)
        assert abs((pose[2] - float(targets[i, 2]) + np.pi) % (2 * np.pi) - np.pi) <= TURN / 2 + 1e-3, i
        assert n <= 2 * d0 / 0.25 + 60, (i, n, d0)
