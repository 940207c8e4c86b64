"""Navigation (mindjax.scenes.navigation): occupancy grid, JAX distance fields, geodesic distance."""

from __future__ import annotations

import heapq
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mindjax.scenes import navigation
from mindjax.scenes.arrays import PARK_Z
from mindjax.scenes.config import AGENT_RADIUS, AGENT_TOP, HouseConfig
from mindjax.scenes.generator import generate_house
from mindjax.scenes.navigation import distance_field, geodesic_distance

SHAPE = (11, 14)  # small, non-square grid for the reference comparisons (catches i/j mix-ups)
SQRT2 = np.sqrt(2.0)

# One compiled callable per grid shape, reused by every test.
_df = jax.jit(distance_field)
_df_many = jax.jit(jax.vmap(distance_field, in_axes=(None, None, None, 0)))
_geo_many = jax.jit(jax.vmap(geodesic_distance, in_axes=(None, 0)))


# ---------------------------------------------------------------------------
# Reference: plain Dijkstra in NumPy
# ---------------------------------------------------------------------------


def reference_distance(free, origin, cell, target):
    """Dijkstra over 8-connected moves without corner cutting, seeded like `seed_distances`."""
    free = np.asarray(free, bool)
    n, m = free.shape
    origin = np.asarray(origin, float)
    target = np.asarray(target, float)
    dist = np.full((n, m), np.inf)
    # the target's cell as `cell_of` finds it, in float32 (a target on a cell boundary may round either way)
    f32 = np.float32
    ti, tj = (int(v) for v in np.floor((target.astype(f32) - origin.astype(f32)) / f32(cell)))
    heap = []
    for i in range(ti - 1, ti + 2):
        for j in range(tj - 1, tj + 2):
            if 0 <= i < n and 0 <= j < m and free[i, j]:
                c = origin + (np.array([i, j]) + 0.5) * cell
                dist[i, j] = float(np.linalg.norm(c - target))
                heapq.heappush(heap, (dist[i, j], i, j))
    while heap:
        d, i, j = heapq.heappop(heap)
        if d > dist[i, j]:
            continue
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                if not (di or dj):
                    continue
                a, b = i + di, j + dj
                if not (0 <= a < n and 0 <= b < m and free[a, b]):
                    continue
                if di and dj and not (free[i + di, j] and free[i, j + dj]):
                    continue  # no corner cutting
                nd = d + (SQRT2 if di and dj else 1.0) * cell
                if nd < dist[a, b]:
                    dist[a, b] = nd
                    heapq.heappush(heap, (nd, a, b))
    return dist


def _field(free, origin, cell, target):
    return _df(jnp.asarray(free), jnp.asarray(origin, jnp.float32), jnp.float32(cell), jnp.asarray(target, jnp.float32))


def _assert_fields_equal(got, want):
    got = np.asarray(got, np.float64)
    assert got.shape == want.shape
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    fin = np.isfinite(want)
    np.testing.assert_allclose(got[fin], want[fin], atol=1e-4, rtol=1e-5)


# ---------------------------------------------------------------------------
# distance_field against the reference
# ---------------------------------------------------------------------------


@st.composite
def grid_problem(draw):
    density = draw(st.sampled_from([0.0, 0.15, 0.3, 0.45]))
    free = draw(hnp.arrays(np.bool_, SHAPE, elements=st.floats(0, 1).map(lambda u: u >= density)))
    cell = draw(st.sampled_from([0.1, 0.25, 1.0]))
    origin = np.array([draw(st.floats(-3, 3)), draw(st.floats(-3, 3))]).round(3)
    # a target anywhere in the grid (also on a blocked cell, or at the edge)
    u = np.array([draw(st.floats(0.001, 0.999)) * SHAPE[0], draw(st.floats(0.001, 0.999)) * SHAPE[1]])
    return free, origin, cell, origin + u * cell


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(grid_problem())
def test_distance_field_matches_dijkstra(problem):
    free, origin, cell, target = problem
    df = _field(free, origin, cell, target)
    want = reference_distance(free, origin, cell, target)
    _assert_fields_equal(df.dist, want)
    assert not np.any(np.isfinite(np.asarray(df.dist))[~free])  # blocked cells are never reached


def test_distance_field_maze_and_unreachable():
    """A serpentine corridor (long detours, many relaxation rounds) plus a sealed-off pocket."""
    free = np.ones(SHAPE, bool)
    for i in range(2, SHAPE[0] - 1, 2):
        free[i, :] = False
        free[i, (SHAPE[1] - 1) if (i // 2) % 2 else 0] = True
    free[0:2, 3] = False  # seals cells [0:2, 0:3] off (row 2 is a wall there)
    origin, cell = np.array([-0.5, 1.0]), 0.1
    target = origin + np.array([SHAPE[0] - 0.5, 0.5]) * cell  # far corner from the pocket
    df = _field(free, origin, cell, target)
    want = reference_distance(free, origin, cell, target)
    _assert_fields_equal(df.dist, want)
    d = np.asarray(df.dist)
    assert np.all(np.isinf(d[0:2, 0:3]))
    assert np.isfinite(d[0, 5]) and d[0, 5] > 3.0  # a long way round: more than 30 cells


def test_diagonal_needs_both_orthogonal_neighbours():
    free = np.ones((11, 14), bool)
    free[:, 5] = False
    free[6, 5] = True  # a one-cell gap in a wall
    origin, cell = np.zeros(2), 1.0
    target = np.array([6.5, 2.5])
    d = np.asarray(_field(free, origin, cell, target).dist)
    _assert_fields_equal(d, reference_distance(free, origin, cell, target))
    # from the gap (6, 5) to (7, 6): a diagonal whose corners (7, 5) is blocked -> 2 moves, not sqrt 2
    assert d[7, 6] == pytest.approx(d[6, 5] + 2.0, abs=1e-4)
    assert d[6, 6] == pytest.approx(d[6, 5] + 1.0, abs=1e-4)


def test_seeds_hold_straight_line_distance():
    free = np.ones(SHAPE, bool)
    origin, cell = np.array([0.3, -0.2]), 0.1
    target = origin + np.array([4.3, 7.8]) * cell
    d = np.asarray(_field(free, origin, cell, target).dist)
    for i, j in itertools.product((3, 4, 5), (6, 7, 8)):
        c = origin + (np.array([i, j]) + 0.5) * cell
        assert d[i, j] == pytest.approx(np.linalg.norm(c - target), abs=1e-5)
    s = np.asarray(navigation.seed_distances(jnp.asarray(free), origin, cell, jnp.asarray(target)))
    assert np.isfinite(s).sum() == 9


# ---------------------------------------------------------------------------
# A real house
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def house():
    return generate_house(11, HouseConfig())


@pytest.fixture(scope="module")
def house_fields(house):
    """Distance fields (one vmapped jit call) from a handful of free cell centres of a real house."""
    free, origin = house.nav_grid()
    cell = house.config.cell_size
    # cells whose whole 3x3 block is free (there the seed's straight lines are grid moves too)
    open3 = free.copy()
    for di, dj in itertools.product((-1, 0, 1), repeat=2):
        open3 &= np.roll(np.roll(free, di, 0), dj, 1)
    open3[[0, -1], :] = open3[:, [0, -1]] = False
    rng = np.random.default_rng(0)
    inner, edge = np.argwhere(open3), np.argwhere(free & ~open3)  # and cells next to furniture and walls
    cells = np.concatenate([inner[rng.choice(len(inner), 4, replace=False)], edge[rng.choice(len(edge), 4, replace=False)]])
    pts = np.asarray(origin) + (cells + 0.5) * cell
    dfs = _df_many(jnp.asarray(free), jnp.asarray(origin, jnp.float32), jnp.float32(cell), jnp.asarray(pts, jnp.float32))
    return free, np.asarray(origin), cell, cells, pts, np.asarray(dfs.dist)


def test_house_field_reaches_all_free_cells(house_fields):
    free, origin, cell, cells, pts, dist = house_fields
    for d in dist:
        assert np.all(np.isfinite(d[free])) and np.all(np.isinf(d[~free]))
        assert d[free].max() > 3.0


def test_triangle_inequality_on_house(house_fields):
    free, origin, cell, cells, pts, dist = house_fields
    d = np.array([[dist[a][tuple(cells[b])] for b in range(len(cells))] for a in range(len(cells))])
    np.testing.assert_allclose(np.diag(d), 0.0, atol=1e-6)
    np.testing.assert_allclose(d, d.T, atol=1e-4)  # on cell centres the field is symmetric
    for a, b, c in itertools.permutations(range(len(cells)), 3):
        assert d[a, c] <= d[a, b] + d[b, c] + 1e-4, (a, b, c)
        # never shorter than the straight line
        assert d[a, c] >= np.linalg.norm(pts[a] - pts[c]) - 1e-4


def test_house_field_matches_dijkstra(house_fields):
    free, origin, cell, cells, pts, dist = house_fields
    for k in (0, -1):  # an open-floor target and one beside an obstacle
        _assert_fields_equal(dist[k], reference_distance(free, origin, cell, pts[k]))


# ---------------------------------------------------------------------------
# geodesic_distance
# ---------------------------------------------------------------------------


def test_geodesic_zero_at_target_and_near_euclidean_in_open_grid():
    free = np.ones(SHAPE, bool)
    origin, cell = np.array([1.0, -2.0]), 0.1
    target = origin + np.array([5.3, 6.6]) * cell
    df = _field(free, origin, cell, target)
    assert float(geodesic_distance(df, jnp.asarray(target))) == pytest.approx(0.0, abs=1e-6)
    rng = np.random.default_rng(1)
    xy = origin + rng.uniform(0, 1, (300, 2)) * np.array(SHAPE) * cell
    geo = np.asarray(_geo_many(df, jnp.asarray(xy, jnp.float32)))
    euc = np.linalg.norm(xy - target, axis=1)
    assert np.all(geo >= euc - 1e-5)
    assert np.all(geo - euc <= cell + 1e-5), (geo - euc).max()


def test_geodesic_points_near_target_use_the_straight_line():
    free = np.ones(SHAPE, bool)
    origin, cell = np.zeros(2), 0.25
    target = np.array([1.3, 2.1])
    df = _field(free, origin, cell, target)
    for off in ([0.1, 0.0], [-0.2, 0.15], [0.0, -0.24]):
        p = target + np.array(off)
        assert float(geodesic_distance(df, jnp.asarray(p, jnp.float32))) == pytest.approx(np.linalg.norm(off), abs=1e-5)


@settings(max_examples=25, deadline=None)
@given(grid_problem(), st.integers(0, 2**32 - 1))
def test_geodesic_at_least_euclidean(problem, seed):
    free, origin, cell, target = problem
    df = _field(free, origin, cell, target)
    rng = np.random.default_rng(seed)
    xy = origin + rng.uniform(0, 1, (64, 2)) * np.array(SHAPE) * cell
    geo = np.asarray(_geo_many(df, jnp.asarray(xy, jnp.float32)))
    euc = np.linalg.norm(xy - np.asarray(target, np.float32), axis=1)
    assert np.all(geo >= euc - 1e-4)


def test_geodesic_inf_in_unreachable_region():
    free = np.ones(SHAPE, bool)
    free[:, 6] = False  # a wall: y cells 0..5 and 7..13 do not meet
    origin, cell = np.zeros(2), 0.1
    target = np.array([0.52, 0.31])
    df = _field(free, origin, cell, target)
    d = np.asarray(df.dist)
    assert np.all(np.isfinite(d[:, :6])) and np.all(np.isinf(d[:, 6:]))
    far = np.array([[x, y] for x in np.linspace(0.01, 1.09, 7) for y in np.linspace(0.71, 1.39, 7)])
    near = np.array([[x, y] for x in np.linspace(0.01, 1.09, 7) for y in np.linspace(0.01, 0.59, 7)])
    assert np.all(np.isinf(np.asarray(_geo_many(df, jnp.asarray(far, jnp.float32)))))
    assert np.all(np.isfinite(np.asarray(_geo_many(df, jnp.asarray(near, jnp.float32)))))


def test_geodesic_jit_and_vmap_agree_with_eager():
    free = np.ones(SHAPE, bool)
    free[3:8, 4] = False
    free[5, 4:10] = False
    origin, cell = np.array([-0.4, 0.2]), 0.1
    target = origin + np.array([2.5, 2.5]) * cell
    df = _field(free, origin, cell, target)
    rng = np.random.default_rng(2)
    xy = origin + rng.uniform(-0.5, 1.5, (40, 2)) * np.array(SHAPE) * cell  # also points off the grid
    eager = np.array([float(geodesic_distance(df, jnp.asarray(p, jnp.float32))) for p in xy])
    one = jax.jit(geodesic_distance)
    jitted = np.array([float(one(df, jnp.asarray(p, jnp.float32))) for p in xy])
    vm = np.asarray(_geo_many(df, jnp.asarray(xy, jnp.float32)))
    np.testing.assert_array_equal(np.isinf(eager), np.isinf(vm))
    fin = np.isfinite(eager)
    np.testing.assert_allclose(jitted[fin], eager[fin], atol=1e-5)
    np.testing.assert_allclose(vm[fin], eager[fin], atol=1e-5)
    # the detour around the wall shows up
    behind = origin + np.array([7.5, 6.5]) * cell
    assert float(geodesic_distance(df, jnp.asarray(behind, jnp.float32))) > np.linalg.norm(behind - target) + 0.05


def test_distance_field_vmaps_over_targets():
    free = np.ones(SHAPE, bool)
    free[2:9, 7] = False
    origin, cell = np.zeros(2), 0.1
    targets = np.array([[0.15, 0.15], [0.95, 1.25], [0.55, 0.75]])
    dfs = _df_many(jnp.asarray(free), jnp.asarray(origin, jnp.float32), jnp.float32(cell), jnp.asarray(targets, jnp.float32))
    assert dfs.dist.shape == (3, *SHAPE)
    for k, t in enumerate(targets):
        _assert_fields_equal(dfs.dist[k], reference_distance(free, origin, cell, t))


# ---------------------------------------------------------------------------
# occupancy_grid
# ---------------------------------------------------------------------------


def _reference_occupancy(box_center, box_half, rect, origin, cell, shape, radius, top):
    """free, and `edge` (cells within 1e-6 of a decision boundary, which float rounding may flip)."""
    xs = origin[0] + (np.arange(shape[0]) + 0.5) * cell
    ys = origin[1] + (np.arange(shape[1]) + 0.5) * cell
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    free = (X >= rect[0]) & (X <= rect[2]) & (Y >= rect[1]) & (Y <= rect[3])
    edge = np.zeros(shape, bool)
    for c, h in zip(box_center, box_half):
        if c[2] - h[2] >= top or c[2] + h[2] <= 0.0:
            continue
        dist = np.hypot(np.maximum(np.abs(X - c[0]) - h[0], 0), np.maximum(np.abs(Y - c[1]) - h[1], 0))
        free &= dist > radius
        edge |= np.abs(dist - radius) < 1e-6
    return free, edge


@st.composite
def boxes(draw):
    n = draw(st.integers(0, 5))
    out_c, out_h = [], []
    for _ in range(n):
        c = [draw(st.floats(-0.5, 3.5)), draw(st.floats(-0.5, 2.5)), draw(st.floats(-1.0, 3.0))]
        h = [draw(st.floats(0.01, 0.8)), draw(st.floats(0.01, 0.8)), draw(st.floats(0.01, 1.0))]
        out_c.append(c)
        out_h.append(h)
    return np.array(out_c, float).reshape(-1, 3), np.array(out_h, float).reshape(-1, 3)


@settings(max_examples=60, deadline=None)
@given(boxes(), st.sampled_from([0.05, 0.1]), st.floats(0.05, 0.4))
def test_occupancy_grid_matches_brute_force(bx, cell, radius):
    c, h = bx
    rect, origin, shape = (0.0, 0.0, 3.0, 2.0), (-0.3, -0.3), (int(3.6 / cell), int(2.6 / cell))
    got = navigation.occupancy_grid(c, h, rect, origin, cell, shape, radius, AGENT_TOP)
    want, edge = _reference_occupancy(c, h, rect, origin, cell, shape, radius, AGENT_TOP)
    assert got.shape == shape and got.dtype == bool
    np.testing.assert_array_equal(got[~edge], want[~edge])


def test_occupancy_blocks_within_radius_of_footprint():
    cell, r = 0.1, AGENT_RADIUS
    origin, shape, rect = (0.0, 0.0), (40, 30), (0.0, 0.0, 4.0, 3.0)
    c, h = np.array([[2.0, 1.5, 0.4]]), np.array([[0.5, 0.3, 0.4]])  # footprint x 1.5..2.5, y 1.2..1.8
    free = navigation.occupancy_grid(c, h, rect, origin, cell, shape, r, AGENT_TOP)
    # cell centres are at (i + 0.5) * 0.1
    assert not free[19, 14]  # (1.95, 1.45): inside the footprint
    assert not free[13, 14]  # (1.35, 1.45): 0.15 m left of the footprint
    assert free[12, 14]  # (1.25, 1.45): 0.25 m away
    assert not free[19, 19]  # (1.95, 1.95): 0.15 m beyond the far side
    assert free[19, 20]  # 0.25 m beyond
    assert free[26, 19]  # (2.65, 1.95): corner offset (0.15, 0.15) is 0.212 m > r: the corner is round
    assert not free[26, 18]  # (2.65, 1.85): corner offset (0.15, 0.05) is 0.158 m
    assert not free[25, 19]  # (2.55, 1.95): corner offset (0.05, 0.15)
    assert free[27, 20]  # corner offset (0.25, 0.25): 0.35 m
    # without the box everything inside the rect is free
    assert navigation.occupancy_grid(c[:0], h[:0], rect, origin, cell, shape, r, AGENT_TOP).all()


def test_occupancy_ignores_boxes_above_agent_top_and_below_floor():
    cell = 0.1
    origin, shape, rect = (0.0, 0.0), (40, 30), (0.0, 0.0, 4.0, 3.0)
    hi = np.array([[2.0, 1.5, AGENT_TOP + 0.5]]), np.array([[0.5, 0.3, 0.4]])  # bottom at AGENT_TOP + 0.1
    at = np.array([[2.0, 1.5, AGENT_TOP + 0.4]]), np.array([[0.5, 0.3, 0.4]])  # bottom exactly AGENT_TOP
    dips = np.array([[2.0, 1.5, AGENT_TOP + 0.3]]), np.array([[0.5, 0.3, 0.4]])  # bottom 0.1 below AGENT_TOP
    parked = np.array([[2.0, 1.5, PARK_Z]]), np.array([[0.5, 0.3, 0.01]])
    lintel = np.array([[2.0, 1.5, 2.4]]), np.array([[0.5, 0.05, 0.3]])  # a door lintel at 2.1..2.7 m
    for c, h in (hi, at, parked, lintel):
        assert navigation.occupancy_grid(c, h, rect, origin, cell, shape, AGENT_RADIUS, AGENT_TOP).all()
    assert not navigation.occupancy_grid(*dips, rect, origin, cell, shape, AGENT_RADIUS, AGENT_TOP)[19, 14]


def test_occupancy_house_rect():
    cell = 0.1
    free = navigation.occupancy_grid(np.zeros((0, 3)), np.zeros((0, 3)), (0.0, 0.0, 1.0, 0.5), (-0.3, -0.3),
                                     cell, (20, 12), AGENT_RADIUS, AGENT_TOP)
    xs = -0.3 + (np.arange(20) + 0.5) * cell
    ys = -0.3 + (np.arange(12) + 0.5) * cell
    want = ((xs >= 0) & (xs <= 1.0))[:, None] & ((ys >= 0) & (ys <= 0.5))[None, :]
    np.testing.assert_array_equal(free, want)


def test_house_grid_ignores_padding_boxes():
    h = generate_house(4, HouseConfig())
    a = h.to_arrays(h.n_boxes + 9)
    free, origin = h.nav_grid()
    padded = navigation.occupancy_grid(a.box_center, a.box_half, (0.0, 0.0, *h.size), origin, h.config.cell_size,
                                       h.config.grid_shape, h.config.agent_radius, AGENT_TOP)
    np.testing.assert_array_equal(padded, free)
    # and every object box reaching below AGENT_TOP blocks the cell under its centre
    for i in np.flatnonzero(~h.box_is_wall):
        c, hf = h.box_center[i], h.box_half[i]
        if c[2] - hf[2] < AGENT_TOP:
            ij = np.floor((c[:2] - np.asarray(origin)) / h.config.cell_size).astype(int)
            assert not free[tuple(ij)]


def test_n_components():
    free = np.zeros((6, 6), bool)
    free[0, 0] = free[1, 1] = True  # diagonal only: two 4-components
    assert navigation.n_components(free) == 2
    free[0, 1] = True
    assert navigation.n_components(free) == 1
    free[4:, 4:] = True
    assert navigation.n_components(free) == 2
