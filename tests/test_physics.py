"""Agent physics (mindjax.sim.physics): free-space moves, contact with walls and furniture, no penetration.

Every rollout goes through ONE jitted function (`mindjax.sim.soak.make_walk`: a
batch of B houses, T actions each, vmapped over the batched Model of
`Physics.batched_house_model`), so the whole file pays for one compile of the
physics step; the soak below chains calls of it.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mindjax.scenes import DEFAULT_MAX_BOXES
from mindjax.scenes.config import AGENT_RADIUS, AGENT_TOP, CONTACT_SKIN
from mindjax.scenes.generator import generate_house
from mindjax.actions import FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from mindjax.sim.physics import Physics, PhysicsConfig
from mindjax.sim.soak import make_walk, random_actions

B = 8  # houses per batch
T = 60  # actions per rollout
CLEAR = AGENT_RADIUS + CONTACT_SKIN  # how far the contact keeps the agent's centre from a footprint
OPEN = 0.6  # m: "free space" poses are at least this far from every blocking box
MAX_PENETRATION = 0.002  # m into the body (AGENT_RADIUS) tolerated after any action
SOAK_MIN_CLEARANCE = AGENT_RADIUS - MAX_PENETRATION  # 0.198 m, centre to any blocking footprint
BATCHED_FIELDS = ("geom_pos", "geom_size", "geom_rbound", "geom_rgba")


def wrap_angle(a):
    """An angle (radians) in [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


# ---------------------------------------------------------------------------
# Reference geometry in NumPy (independent of the physics code)
# ---------------------------------------------------------------------------


def blocking_boxes(house):
    """(center (N, 2), half (N, 2), is_wall, is_object) of the boxes whose z range meets [0, AGENT_TOP)."""
    c, h = np.asarray(house.box_center, float), np.asarray(house.box_half, float)
    keep = (c[:, 2] - h[:, 2] < AGENT_TOP) & (c[:, 2] + h[:, 2] > 0.0)
    return c[keep, :2], h[keep, :2], np.asarray(house.box_is_wall)[keep], np.asarray(house.box_object)[keep] >= 0


def footprint_dist(xy, center, half):
    """(..., N) 2-D distance from points xy (..., 2) to each box footprint (0 inside)."""
    gap = np.maximum(np.abs(np.asarray(xy, float)[..., None, :] - center) - half, 0.0)
    return np.linalg.norm(gap, axis=-1)


def segment_hits_box(p0, p1, center, half):
    """(N,) does the segment p0 -> p1 meet the interior of each footprint? (Liang-Barsky slab test)."""
    d = p1 - p0
    lo, hi = center - half, center + half
    t0, t1 = np.zeros(len(center)), np.ones(len(center))
    for k in range(2):
        if abs(d[k]) < 1e-12:
            inside = (p0[k] > lo[:, k]) & (p0[k] < hi[:, k])
            t1 = np.where(inside, t1, -1.0)
            continue
        a, b = (lo[:, k] - p0[k]) / d[k], (hi[:, k] - p0[k]) / d[k]
        t0 = np.maximum(t0, np.minimum(a, b))
        t1 = np.minimum(t1, np.maximum(a, b))
    return t0 < t1


def open_cells(house, clearance):
    """World (x, y) of the nav-grid cell centres at least `clearance` from every blocking box."""
    free, origin = house.nav_grid()
    cell = house.config.cell_size
    ij = np.argwhere(free)
    xy = np.asarray(origin) + (ij + 0.5) * cell
    c, h, _, _ = blocking_boxes(house)
    return xy[footprint_dist(xy, c, h).min(axis=-1) >= clearance]


def stack(trees):
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


# ---------------------------------------------------------------------------
# The one compiled rollout
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def physics():
    return Physics(PhysicsConfig())


@pytest.fixture(scope="module")
def walk(physics):
    """The module's one compiled walk: walk(scenes (B,), poses (B, 3), actions (B, T)) -> SoakResult."""
    run = make_walk(physics)

    def call(scenes, poses, actions):
        poses = jnp.asarray(poses, jnp.float32)
        actions = jnp.asarray(actions, jnp.int32)
        assert poses.shape == (B, 3) and actions.shape == (B, T)
        return jax.device_get(run(scenes, poses, actions))

    return call


@pytest.fixture(scope="module")
def rollout(walk):
    """rollout(scenes (B,), poses (B, 3), actions (B, T)) -> poses (B, T + 1, 3), the start included."""
    return lambda scenes, poses, actions: np.asarray(walk(scenes, poses, actions).poses, float)


def houses_and_scenes(seeds, max_boxes=DEFAULT_MAX_BOXES):
    houses = [generate_house(int(s)) for s in seeds]
    return houses, stack([h.to_arrays(max_boxes) for h in houses])


@pytest.fixture(scope="module")
def batch():
    return houses_and_scenes(range(B))


# ---------------------------------------------------------------------------
# Free space: exact primitive moves
# ---------------------------------------------------------------------------


def test_free_space_moves_are_exact(rollout, batch):
    houses, scenes = batch
    rng = np.random.default_rng(0)
    poses = []
    for h in houses:
        cells = open_cells(h, OPEN)
        assert len(cells) > 0, f"house {h.seed} has no open cell"
        xy = cells[rng.integers(len(cells))]
        poses.append([xy[0], xy[1], rng.uniform(-np.pi, np.pi)])
    poses = np.asarray(poses)
    plan = [FORWARD, TURN_LEFT, TURN_RIGHT, STOP, TURN_LEFT, TURN_LEFT, TURN_RIGHT, STOP]
    actions = np.full((B, T), STOP)
    actions[:, :len(plan)] = plan
    # second half of the batch turns first, so forward also runs from a turned yaw
    actions[B // 2:, :3] = [TURN_RIGHT, FORWARD, TURN_LEFT]
    out = rollout(scenes, poses, actions)
    turn = math.radians(9.0)
    for b in range(B):
        for t in range(T):
            p0, p1, a = out[b, t], out[b, t + 1], actions[b, t]
            moved = p1[:2] - p0[:2]
            dyaw = float(wrap_angle(p1[2] - p0[2]))
            where = f"house {houses[b].seed}, action {t} ({a})"
            if a == FORWARD:
                expect = 0.25 * np.array([np.cos(p0[2]), np.sin(p0[2])])
                assert np.linalg.norm(moved - expect) < 0.02, f"{where}: moved {moved}, expected {expect}"
                assert abs(dyaw) < 1e-4, where
            elif a in (TURN_LEFT, TURN_RIGHT):
                want = turn if a == TURN_LEFT else -turn
                assert abs(dyaw - want) < math.radians(0.5), f"{where}: yaw changed by {math.degrees(dyaw):.3f} deg"
                assert np.linalg.norm(moved) < 1e-3, f"{where}: a turn moved the agent by {moved}"
            else:
                np.testing.assert_array_equal(p1, p0, err_msg=f"{where}: stop moved the agent")


# ---------------------------------------------------------------------------
# Walls and furniture stop the agent
# ---------------------------------------------------------------------------


def _first_contact(xy, d, center, half, t_max=4.0):
    """(t, box) where the centre, going straight from xy along d, first comes within CLEAR of a footprint."""
    ts = np.arange(0.0, t_max, 0.001)
    dist = footprint_dist(xy + ts[:, None] * d, center, half)
    hit = np.nonzero(dist.min(axis=1) <= CLEAR)[0]
    if not len(hit):
        return None, None
    k = hit[0]
    return ts[k], int(np.argmin(dist[k]))


def _head_on_approach(house, want_wall, rng):
    """A start pose facing one axis direction whose first obstacle (wall or furniture) is met face on."""
    c, h, is_wall, is_obj = blocking_boxes(house)
    cells = open_cells(house, OPEN)
    dirs = [(0.0, np.array([1.0, 0.0])), (np.pi / 2, np.array([0.0, 1.0])),
            (np.pi, np.array([-1.0, 0.0])), (-np.pi / 2, np.array([0.0, -1.0]))]
    for i in rng.permutation(len(cells)):
        for yaw, d in dirs:
            t, k = _first_contact(cells[i], d, c, h)
            if t is None or not 0.5 <= t <= 3.0:
                continue
            if not (is_wall[k] if want_wall else is_obj[k]):
                continue
            # face on: the path's centre line crosses the face well inside its extent
            lat = 1 - np.argmax(np.abs(d))
            if abs(cells[i][lat] - c[k, lat]) > h[k, lat] - 0.05:
                continue
            return np.array([*cells[i], yaw]), cells[i] + t * d, k
    raise AssertionError(f"house {house.seed}: no head-on approach to a {'wall' if want_wall else 'piece of furniture'}")


def test_walls_and_furniture_stop_the_agent(rollout, batch):
    houses, scenes = batch
    rng = np.random.default_rng(1)
    starts, stops, targets = [], [], []
    for b, house in enumerate(houses):
        pose, stop_xy, k = _head_on_approach(house, want_wall=b < B // 2, rng=rng)
        starts.append(pose)
        stops.append(stop_xy)
        targets.append(k)
    out = rollout(scenes, np.asarray(starts), np.full((B, T), FORWARD))
    for b, house in enumerate(houses):
        c, h, _, _ = blocking_boxes(house)
        kind = "wall" if b < B // 2 else "furniture"
        final = out[b, -1]
        # stopped: the last several forwards changed nothing
        assert np.abs(out[b, -10:, :2] - final[:2]).max() < 1e-3, f"house {house.seed} ({kind}): still moving"
        assert abs(wrap_angle(final[2] - starts[b][2])) < 1e-3
        # in front of the obstacle, at the contact distance, where the straight path first meets it
        gap = footprint_dist(final[:2], c, h)
        assert abs(gap[targets[b]] - CLEAR) < 0.03, f"house {house.seed} ({kind}): {gap[targets[b]]:.3f} m from it"
        assert gap.min() > AGENT_RADIUS - MAX_PENETRATION
        assert np.linalg.norm(final[:2] - stops[b]) < 0.03, f"house {house.seed} ({kind}): stopped at {final[:2]}, expected {stops[b]}"


# ---------------------------------------------------------------------------
# Property: random walks never penetrate, leave the house or tunnel through a wall
# ---------------------------------------------------------------------------

def _generates(seed):
    try:
        generate_house(int(seed))
        return True
    except ValueError:
        return False


ACTIONS = st.sampled_from([FORWARD, FORWARD, FORWARD, FORWARD, TURN_LEFT, TURN_RIGHT, STOP])


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(
    base=st.integers(min_value=0, max_value=50_000),
    pose_seed=st.integers(min_value=0, max_value=2**31 - 1),
    actions=hnp.arrays(np.int32, (B, T), elements=ACTIONS),
)
def test_random_walks_stay_clear_of_boxes(rollout, base, pose_seed, actions):
    seeds = base * B + np.arange(B)
    # about 1 seed in 400 fails in the house generator itself (scenes.generator _place_on draws
    # uniform(lo, hi) with hi < lo by rounding); that is not this file's subject
    assume(all(_generates(s) for s in seeds))
    houses, scenes = houses_and_scenes(seeds)
    rng = np.random.default_rng(pose_seed)
    starts = []
    for house in houses:
        free, origin = house.nav_grid()
        ij = np.argwhere(free)
        xy = np.asarray(origin) + (ij[rng.integers(len(ij))] + 0.5) * house.config.cell_size
        starts.append([xy[0], xy[1], rng.uniform(-np.pi, np.pi)])
    out = rollout(scenes, np.asarray(starts), actions)
    for b, house in enumerate(houses):
        c, h, is_wall, _ = blocking_boxes(house)
        xy = out[b, :, :2]
        pen = AGENT_RADIUS - footprint_dist(xy, c, h).min(axis=-1)
        t = int(np.argmax(pen))
        assert pen[t] <= MAX_PENETRATION, f"house {house.seed}: {pen[t]:.3f} m into a box after {t} actions"
        x0, y0, x1, y1 = house.bounds
        assert np.all((xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1)), f"house {house.seed}: left the house"
        for t in range(T):
            crossed = segment_hits_box(xy[t], xy[t + 1], c[is_wall], h[is_wall])
            assert not crossed.any(), f"house {house.seed}: action {t} passed through a wall ({xy[t]} -> {xy[t + 1]})"



# ---------------------------------------------------------------------------
# Soak: under load the body never enters a box
# ---------------------------------------------------------------------------

SOAK_ROUNDS = 40  # walks of T actions per house; each starts with a head-on approach


def test_soak_body_never_enters_a_box(walk, batch):
    """The CI-size soak (benchmarks/soak.py runs 100,000 actions in 32 houses): SOAK_ROUNDS x B walks of
    T actions, every one forward-heavy random actions (mindjax.sim.soak.random_actions, never stop)
    after two forwards from a head-on approach to a wall or a piece of furniture. Across the walks the
    approach's free distance sweeps a whole action (0.25 m) in steps under 1 mm, so the first contact falls
    in every substep at every depth, the last substep's included (the case that, at a constant rate of
    5 cm a substep, left the body 10 mm in the box: 0.1900 m). After every action the centre stays
    SOAK_MIN_CLEARANCE from every blocking footprint (NumPy reference geometry), and the walk never
    leaves the house."""
    houses, scenes = batch
    rng = np.random.default_rng(3)
    approaches = [_head_on_approach(house, want_wall=b % 2 == 0, rng=rng) for b, house in enumerate(houses)]
    worst = (np.inf, None)
    key = jax.random.key(3)
    for r in range(SOAK_ROUNDS):
        starts = []
        for b, (pose, stop_xy, _) in enumerate(approaches):
            d = np.array([np.cos(pose[2]), np.sin(pose[2])])
            free = 2 * 0.25 - 0.25 * (r + b / B) / SOAK_ROUNDS  # (0.25, 0.5]: met in the second forward
            starts.append([*(stop_xy - free * d), pose[2]])
        key, sub = jax.random.split(key)
        actions = np.array(random_actions(sub, (B, T)))
        actions[:, :2] = FORWARD
        out = walk(scenes, np.asarray(starts), actions)
        for b, house in enumerate(houses):
            c, h, _, _ = blocking_boxes(house)
            xy = np.asarray(out.poses[b, 1:, :2], float)
            clear = footprint_dist(xy, c, h).min(axis=-1)
            t = int(np.argmin(clear))
            if clear[t] < worst[0]:
                worst = (float(clear[t]), f"house {house.seed}, walk {r}, after action {t} at {xy[t]}")
            # the walk's own figure (Physics.clearance) is the reference's
            np.testing.assert_allclose(out.clearance[b, 1:], clear, atol=1e-4)
            x0, y0, x1, y1 = house.bounds
            assert np.all((xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1)), f"house {house.seed}: left the house"
    assert worst[0] >= SOAK_MIN_CLEARANCE, (
        f"{worst[1]}: the centre came within {worst[0]:.4f} m of a box footprint "
        f"({AGENT_RADIUS - worst[0]:.4f} m into the {AGENT_RADIUS} m body)")


# ---------------------------------------------------------------------------
# Houses as batched Model fields
# ---------------------------------------------------------------------------


def test_batched_house_model(physics, batch):
    houses, scenes = batch
    model, in_axes = physics.batched_house_model(scenes)
    template = physics.model
    axes = dict(jax.tree_util.tree_flatten_with_path(in_axes, is_leaf=lambda x: x is None)[0])
    mapped = sorted(jax.tree_util.keystr(p).lstrip(".") for p, v in axes.items() if v is not None)
    assert mapped == sorted(BATCHED_FIELDS)
    assert all(axes[p] == 0 for p in axes if axes[p] is not None)
    for f in BATCHED_FIELDS:
        v, tv = getattr(model, f), getattr(template, f)
        assert v.shape == (B,) + tv.shape, f
    # every other field is the template's, unbatched (what in_axes=None promises)
    for (path, leaf), (_, tleaf) in zip(jax.tree_util.tree_flatten_with_path(model)[0],
                                        jax.tree_util.tree_flatten_with_path(template)[0]):
        if jax.tree_util.keystr(path).lstrip(".") not in BATCHED_FIELDS:
            assert np.shape(leaf) == np.shape(tleaf), jax.tree_util.keystr(path)
    # different houses have different geometry, and house b's fields are house_model(scene b)'s
    s = physics.first_box
    assert not np.allclose(model.geom_pos[0, s:s + DEFAULT_MAX_BOXES], model.geom_pos[1, s:s + DEFAULT_MAX_BOXES])
    for b in (0, B - 1):
        one = physics.house_model(jax.tree.map(lambda x: x[b], scenes))
        for f in BATCHED_FIELDS:
            np.testing.assert_array_equal(getattr(model, f)[b], getattr(one, f), err_msg=f)
    n = houses[0].n_boxes
    np.testing.assert_allclose(model.geom_pos[0, s:s + n], houses[0].box_center, atol=1e-6)
    np.testing.assert_allclose(model.geom_size[0, s:s + n], houses[0].box_half, atol=1e-6)


def test_house_model_rejects_wrong_box_budget(physics):
    scene = generate_house(0).to_arrays(170)
    with pytest.raises(ValueError, match="max_boxes"):
        physics.house_model(scene)


# ---------------------------------------------------------------------------
# Config validation
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("field, value", [
    ("max_boxes", 0), ("max_boxes", 2.5), ("substeps", 0), ("substeps", -3), ("contact_slots", 0),
    ("contact_skin", -0.01), ("forward_m", 0.0), ("turn_deg", -9.0), ("timestep", 0), ("agent_radius", 0.0),
    ("forward_m", "far"), ("speed_ramp", -0.1), ("speed_ramp", 1.0),
])
def test_physics_config_errors_name_the_field(field, value):
    with pytest.raises(ValueError, match=rf"PhysicsConfig\.{field}"):
        PhysicsConfig(**{field: value})
