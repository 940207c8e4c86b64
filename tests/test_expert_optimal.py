"""The minimum-action expert (`mindjax.sim.expert.plan_paths`, batched) is minimal: on hand-made corridors its
paths are the known optimum, and in a generated house its path lengths equal an independent
plain-Python breadth-first search over the same lattice; its plans replay exactly in the physics."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mindjax.scenes import DEFAULT_MAX_BOXES, generate_house
from mindjax.scenes.config import AGENT_RADIUS, CLEARANCE
from mindjax.sim import CameraConfig, EnvConfig, EQAEnv
from mindjax.sim.env import make_episode
from mindjax.sim.expert import END_ZONE, GOAL_RADIUS, clearance_field, plan_paths
from mindjax.sim.physics import PhysicsConfig

PHYS = PhysicsConfig()
L = 200  # the dataset presets' budget
TURN = np.deg2rad(PHYS.turn_deg)

# the batched search the dataset generator runs (mindjax.data.demonstrations); plan_path is the same search
# for one pair (tests/test_expert_demo.py)
_plans = jax.jit(lambda scene, clear, s, t: plan_paths(scene, clear, s, t, PHYS, L))


def _plan(scene, starts, targets):
    return jax.device_get(_plans(scene, clearance_field(scene), jnp.asarray(starts, jnp.float32),
                                 jnp.asarray(targets, jnp.float32)))


@pytest.fixture(scope="module")
def house():
    h = generate_house(3)
    return h, h.to_arrays(DEFAULT_MAX_BOXES)


def _corridors(scene):
    """The house's grid replaced by an L-shaped corridor 1 m wide (x 2-8 m at y 2-3 m, then
    y 2-8 m at x 7-8 m), with no boxes: free cells are those whose centre lies inside."""
    n, m = scene.free.shape
    o, c = np.asarray(scene.grid_origin), float(scene.cell_size)
    x = o[0] + (np.arange(n) + 0.5) * c
    y = o[1] + (np.arange(m) + 0.5) * c
    X, Y = np.meshgrid(x, y, indexing="ij")
    free = ((X > 2) & (X < 8) & (Y > 2) & (Y < 3)) | ((X > 7) & (X < 8) & (Y > 2) & (Y < 8))
    return dataclasses.replace(scene, free=jnp.asarray(free), box_mask=jnp.zeros_like(scene.box_mask))


def _centre(scene, x, y):
    """The centre of the grid cell holding (x, y): starts and targets lie on cell centres, as the dataset's do."""
    o, c = np.asarray(scene.grid_origin), float(scene.cell_size)
    return tuple(o + (np.floor((np.array([x, y]) - o) / c) + 0.5) * c)


def test_corridor_paths_are_the_known_optimum(house):
    scene = _corridors(house[1])
    sx, sy = _centre(scene, 2.55, 2.55)
    # along the corridor, facing along it: only forwards, ceil((d - goal radius) / 0.25) of them
    starts = [(sx, sy, 0.0), (sx, sy, np.pi), (sx, sy, 0.0), (sx, sy, 5 * TURN)]
    tx, ty = sx + 3.0, sy
    cx, cy = _centre(scene, 7.45, 2.55)
    ux, uy = _centre(scene, 7.45, 6.05)
    targets = [(tx, ty, 0.0), (tx, ty, 0.0), (ux, uy, np.pi / 2), (tx, ty, 0.0)]
    p = _plan(scene, starts, targets)
    assert p.found.all() and not p.overflow.any()
    a = [p.actions[i, :p.n_actions[i]].tolist() for i in range(4)]
    fwd = int(np.ceil((3.0 - GOAL_RADIUS) / PHYS.forward_m - 1e-6))
    assert a[0] == [0] * fwd + [3], a[0]
    # facing away: half a turn (20 turns of 9 degrees, all one way) then the same forwards
    assert len(a[1]) == 20 + fwd + 1 and a[1].count(0) == fwd and a[1][-1] == 3, a[1]
    turns = [x for x in a[1] if x in (1, 2)]
    assert len(set(turns)) == 1, a[1]
    # round the corner: along x to the corner, a quarter turn (10 turns), then along y
    along_x = int(np.ceil((cx - sx - GOAL_RADIUS) / PHYS.forward_m))
    assert len(a[2]) <= along_x + 10 + int(np.ceil((uy - cy) / PHYS.forward_m)) + 2, a[2]
    assert a[2].count(1) == 10 and a[2].count(2) == 0, a[2]  # exactly a quarter turn, to the left
    # 45 degrees off the corridor's axis: 5 turns back, then the forwards
    assert len(a[3]) == 5 + fwd + 1 and a[3].count(2) == 5, a[3]


def _reference_bfs(scene, clear, start, target, L):
    """Plain-Python BFS over the same lattice as `plan_path`: exact float32 poses, bins of
    (grid cell, 9-degree yaw bin), the first pose of a layer to reach a bin kept (candidates of a
    layer in the order: forwards of the frontier, then its left turns, then its right turns); a
    forward needs free grid cells at its end and midpoint and the clearance (read bilinearly) there
    at least CLEARANCE, or AGENT_RADIUS within END_ZONE of the start or the target. Returns the
    number of moves or None."""
    free = np.asarray(scene.free)
    o = np.asarray(scene.grid_origin, np.float32)
    c = np.float32(scene.cell_size)
    clear = np.asarray(clear)
    K = 40
    step, turn = np.float32(PHYS.forward_m), np.float32(np.deg2rad(PHYS.turn_deg))
    n, m = free.shape

    def cell(p):
        return int(np.floor((p[0] - o[0]) / c)), int(np.floor((p[1] - o[1]) / c))

    def is_free(p):
        i, j = cell(p)
        return 0 <= i < n and 0 <= j < m and free[i, j]

    def clr(p):
        u = (p - o) / c - np.float32(0.5)
        i0, j0 = int(np.floor(u[0])), int(np.floor(u[1]))
        fx, fy = min(max(u[0] - i0, 0.0), 1.0), min(max(u[1] - j0, 0.0), 1.0)
        i, j = min(max(i0, 0), n - 2), min(max(j0, 0), m - 2)
        return ((1 - fx) * (1 - fy) * clear[i, j] + fx * (1 - fy) * clear[i + 1, j]
                + (1 - fx) * fy * clear[i, j + 1] + fx * fy * clear[i + 1, j + 1])

    def kbin(yaw):
        return int(np.round(yaw / turn)) % K

    def goal(p, k):
        return np.hypot(*(p - np.asarray(target[:2], np.float32))) <= GOAL_RADIUS and k == kbin(np.float32(target[2]))

    p0, y0 = np.asarray(start[:2], np.float32), np.float32(start[2])

    def need(q):
        near = min(np.hypot(*(q - p0)), np.hypot(*(q - np.asarray(target[:2], np.float32)))) <= END_ZONE
        return AGENT_RADIUS if near else CLEARANCE

    k0 = kbin(y0)
    seen = {(cell(p0), k0)}
    layer = [(p0, y0, k0, 0, False)]  # pose, yaw bin, switches between forward and turning, last was forward
    if goal(p0, k0):
        return 0
    for d in range(1, L):
        cands = []
        for p, y, k, sw, fw in layer:
            h = np.array([np.cos(y), np.sin(y)], np.float32)
            e, mid = p + step * h, p + np.float32(0.5) * step * h
            if is_free(e) and is_free(mid) and clr(e) >= need(e) and clr(mid) >= need(mid):
                cands.append((e, y, k, sw + (d > 1 and not fw), True))
        cands += [(p, y + turn, (k + 1) % K, sw + (d > 1 and fw), False) for p, y, k, sw, fw in layer]
        cands += [(p, y - turn, (k - 1) % K, sw + (d > 1 and fw), False) for p, y, k, sw, fw in layer]
        # per unseen bin, the candidate with the fewest switches wins, then the earliest
        best = {}
        for i, (p, y, k, sw, fw) in enumerate(cands):
            b = (cell(p), k)
            if b not in seen and (b not in best or sw < best[b][0]):
                best[b] = (sw, i)
        layer = [cands[i] for i in sorted(i for _, i in best.values())]
        seen.update(best)
        if any(goal(p, k) for p, _, k, _, _ in layer):
            return d
        if not layer:
            return None
    return None


def test_path_lengths_equal_an_independent_bfs(house):
    h, scene = house
    pts = h.free_points()
    rng = np.random.default_rng(5)
    starts, targets = [], []
    while len(starts) < 6:  # pairs 1.5-4 m apart (the reference is plain Python)
        a, b = pts[rng.integers(len(pts))], pts[rng.integers(len(pts))]
        if 1.5 < np.linalg.norm(a - b) < 4:
            starts.append([a[0], a[1], (rng.integers(40) - 20) * TURN])
            targets.append([b[0], b[1], (rng.integers(40) - 20) * TURN])
    p = _plan(scene, starts, targets)
    clear = np.asarray(clearance_field(scene))
    ref = [_reference_bfs(scene, clear, s, t, L) for s, t in zip(starts, targets)]
    assert all(r is not None for r in ref)
    assert p.found.all()
    assert (p.n_actions - 1).tolist() == ref


def test_plans_replay_exactly_in_the_physics(house):
    """Each plan, carried out by `EQAEnv.transition` from its start, ends within 8 cm of the planned
    pose (exactly in the open; near a tight start or target the collision skin may push the agent
    a few cm) and within the goal radius (+ 8 cm) of the target, at the target's heading."""
    h, scene = house
    pts = h.free_points()
    rng = np.random.default_rng(6)
    idx = rng.integers(len(pts), size=(200, 2))
    idx = idx[np.abs(np.linalg.norm(pts[idx[:, 0]] - pts[idx[:, 1]], axis=1) - 3.5) < 1.5][:8]  # 2-5 m apart
    starts = np.c_[pts[idx[:, 0]], (rng.integers(40, size=8) - 20) * TURN].astype(np.float32)
    targets = np.c_[pts[idx[:, 1]], (rng.integers(40, size=8) - 20) * TURN].astype(np.float32)
    p = _plan(scene, starts, targets)
    assert p.found.all(), p.found
    env = EQAEnv(EnvConfig(camera=CameraConfig(width=8, height=8), max_actions=L))

    @jax.jit
    def execute(s, t, acts):
        st = env.reset(jax.random.key(0), scene, make_episode(scene, s, t[:2]))

        def body(st, a):
            nxt = env.transition(st, jnp.maximum(a, 0))
            return jax.tree_util.tree_map(lambda o, nw: jnp.where(a < 0, o, nw), st, nxt), None

        return jax.lax.scan(body, st, acts)[0].pose

    for i in range(8):
        end = np.asarray(execute(starts[i], targets[i], p.actions[i]))
        assert np.linalg.norm(end[:2] - p.end_pose[i, :2]) < 0.08, i
        assert np.linalg.norm(end[:2] - targets[i, :2]) <= GOAL_RADIUS + 0.08, i
        assert abs((end[2] - targets[i, 2] + np.pi) % (2 * np.pi) - np.pi) <= TURN / 2 + 1e-3, i


# each configuration compiles both searches (about 25 s on CI): by default the one whose layers
# overflow the frontier, where the pooled search's order matters most; --slow adds the dataset's
# frontier and the budget that ends searches unfinished
@pytest.mark.parametrize("budget, frontier", [
    pytest.param(L, 8192, marks=pytest.mark.slow), (L, 48), pytest.param(25, 8192, marks=pytest.mark.slow)])
def test_batched_plans_are_bitwise_the_single_search(house, budget, frontier):
    """`plan_paths` (the searches of a batch on one shared pool of frontier poses) gives bitwise the
    plans `plan_path` gives each pair alone: with the dataset's frontier, with a frontier so small
    that layers overflow it (then the first `frontier` poses of a layer are kept, in the single
    search's order), with a budget that ends searches unfinished, and pairs left inactive."""
    from mindjax.sim.expert import plan_path

    h, scene = house
    pts = h.free_points()
    rng = np.random.default_rng(7)
    idx = rng.integers(len(pts), size=(10, 2))
    starts = np.c_[pts[idx[:, 0]], (rng.integers(40, size=10) - 20) * TURN].astype(np.float32)
    targets = np.c_[pts[idx[:, 1]], (rng.integers(40, size=10) - 20) * TURN].astype(np.float32)
    starts[3] = targets[3]  # at the goal already: stop at once
    clear = clearance_field(scene)
    active = np.ones(10, bool)
    active[[4, 9]] = False
    one = jax.jit(jax.vmap(lambda s, t: plan_path(scene, clear, s, t, PHYS, budget, frontier=frontier)))
    pooled = jax.jit(lambda s, t, a: plan_paths(scene, clear, s, t, PHYS, budget, frontier=frontier, active=a))
    want, got = jax.device_get(one(starts, targets)), jax.device_get(pooled(starts, targets, active))
    if frontier == 48:
        assert want.overflow.any(), "the small frontier overflows"
    if budget == 25:
        assert not want.found.all(), "the small budget ends some searches unfinished"
    assert got.n_actions[3] == 1 and got.found[3]
    for f in ("actions", "n_actions", "found", "overflow", "frontier_peak", "end_pose"):
        a, b = np.asarray(getattr(want, f))[active], np.asarray(getattr(got, f))[active]
        assert a.tobytes() == b.tobytes(), (budget, frontier, f)
    assert not got.found[~active].any() and (got.actions[~active] == -1).all()
