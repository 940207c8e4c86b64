"""Procedural houses (mindjax.scenes): determinism, floor plans, furniture, relations, exports, config."""

from __future__ import annotations

import collections
import dataclasses
import itertools
import re

import mujoco
import numpy as np
import pytest
import scipy.ndimage
from hypothesis import given, settings
from hypothesis import strategies as st

from mindjax.scenes import catalogue
from mindjax.scenes.arrays import PARK_Z
from mindjax.scenes.catalogue import COLORS, OBJECT_KINDS, ROOM_TYPES
from mindjax.scenes.config import HouseConfig
from mindjax.scenes.generator import generate_house
from mindjax.scenes.house import RELATIONS

CFG = HouseConfig()
N_HOUSES = 40  # houses checked for structural invariants
N_PRIOR_HOUSES = 250  # houses pooled for the room-type prior statistics (a few seconds of NumPy)
TOUCH = 1e-4  # m: boxes may touch (share a face) within this, but never overlap by more
FOUR = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]])


@pytest.fixture(scope="module")
def houses():
    return [generate_house(seed, CFG) for seed in range(N_HOUSES)]


@pytest.fixture(scope="module")
def prior_houses(houses):
    return houses + [generate_house(seed, CFG) for seed in range(N_HOUSES, N_PRIOR_HOUSES)]


@pytest.fixture(scope="module")
def grids(houses):
    return [h.nav_grid() for h in houses]


def _arrays(h):
    return (h.box_center, h.box_half, h.box_rgba, h.box_is_wall, h.box_object)


def _overlap_3d(a, b, tol=TOUCH):
    """Do two (x0, y0, z0, x1, y1, z1) boxes share a positive volume (beyond `tol` on every axis)?"""
    return all(min(a[k + 3], b[k + 3]) - max(a[k], b[k]) > tol for k in range(3))


def _wall_boxes(h):
    lo = h.box_center - h.box_half
    hi = h.box_center + h.box_half
    return [(*lo[i], *hi[i]) for i in np.flatnonzero(h.box_is_wall)]


# ---------------------------------------------------------------------------
# Determinism
# ---------------------------------------------------------------------------


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_same_seed_gives_bitwise_identical_house(seed):
    a = generate_house(seed, CFG)
    b = generate_house(seed, HouseConfig())  # an equal, separately built config
    assert a.fingerprint() == b.fingerprint()
    for x, y in zip(_arrays(a), _arrays(b)):
        assert x.dtype == y.dtype and np.array_equal(x, y)
    assert (a.size, a.rooms, a.doors, a.objects, a.relations) == (b.size, b.rooms, b.doors, b.objects, b.relations)
    fa, oa = a.nav_grid()
    fb, ob = b.nav_grid()
    assert oa == ob and np.array_equal(fa, fb)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 2))
def test_different_seeds_give_different_houses(seed):
    a = generate_house(seed, CFG)
    b = generate_house(seed + 1, CFG)
    assert a.fingerprint() != b.fingerprint()
    assert a.n_boxes != b.n_boxes or not np.array_equal(a.box_center, b.box_center)


def test_fingerprints_distinct_over_many_seeds(houses):
    assert len({h.fingerprint() for h in houses}) == len(houses)


def test_bad_seed_rejected():
    with pytest.raises(ValueError, match="seed"):
        generate_house(-1, CFG)


# ---------------------------------------------------------------------------
# Catalogue
# ---------------------------------------------------------------------------


def test_catalogue_sizes():
    assert len(ROOM_TYPES) >= 8
    assert len(set(ROOM_TYPES)) == len(ROOM_TYPES)
    assert set(ROOM_TYPES) == set(catalogue.ROOM_STYLES)
    assert len(OBJECT_KINDS) >= 30
    assert len({k.name for k in OBJECT_KINDS}) == len(OBJECT_KINDS)
    for k in OBJECT_KINDS:
        assert 1 <= len(k.parts) <= 4, k.name
        assert k.placement in (catalogue.FLOOR, catalogue.ON, catalogue.WALL), k.name
        assert all(r in ROOM_TYPES for r in k.rooms), k.name
        assert all(p[3] > 0 and p[4] > 0 and p[5] > 0 for p in k.parts), k.name
    assert len(COLORS) >= 8
    rgb = np.array(list(COLORS.values()))
    assert rgb.shape[1] == 3 and np.all((rgb >= 0) & (rgb <= 1))
    assert len({tuple(c) for c in rgb}) == len(rgb)  # distinct colours


def test_standing_kinds_touch_their_support():
    """FLOOR and ON kinds rest on z = 0 of their frame (nothing floats), WALL kinds hang clear of the floor."""
    for k in OBJECT_KINDS:
        bottom = min(p[2] - p[5] for p in k.parts)
        if k.placement == catalogue.WALL:
            assert k.mount_z + bottom > 0.5, k.name
        else:
            assert abs(bottom) < 1e-9, (k.name, bottom)


def test_every_room_type_has_prior_objects():
    for rt in ROOM_TYPES:
        assert any(rt in k.rooms and k.placement == catalogue.FLOOR for k in OBJECT_KINDS), rt


# ---------------------------------------------------------------------------
# Floor plan: rooms, walls, doors
# ---------------------------------------------------------------------------


def test_room_count_and_types(houses):
    counts = set()
    for h in houses:
        n = len(h.rooms)
        counts.add(n)
        assert CFG.min_rooms <= n <= CFG.max_rooms
        assert 2 <= n <= 8
        types = [r.type for r in h.rooms]
        assert len(set(types)) == n, types
        assert all(t in ROOM_TYPES for t in types)
        assert [r.index for r in h.rooms] == list(range(n))
    assert len(counts) >= 4  # the room count actually varies


def test_rooms_tile_the_house(houses):
    for h in houses:
        W, D = h.size
        assert 0 < W <= CFG.max_extent and 0 < D <= CFG.max_extent
        area = 0.0
        for r in h.rooms:
            x0, y0, x1, y1 = r.rect
            assert 0 <= x0 < x1 <= W + 1e-9 and 0 <= y0 < y1 <= D + 1e-9
            assert min(x1 - x0, y1 - y0) >= CFG.min_room_size - 1e-6
            area += (x1 - x0) * (y1 - y0)
        assert area == pytest.approx(W * D, rel=1e-6)
        for a, b in itertools.combinations(h.rooms, 2):
            ox = min(a.rect[2], b.rect[2]) - max(a.rect[0], b.rect[0])
            oy = min(a.rect[3], b.rect[3]) - max(a.rect[1], b.rect[1])
            assert ox <= 1e-6 or oy <= 1e-6, (a, b)


def test_walls_are_full_height(houses):
    for h in houses:
        walls = np.flatnonzero(h.box_is_wall)
        assert len(walls) >= 4
        assert CFG.wall_height >= 2.4
        lo = h.box_center[walls] - h.box_half[walls]
        hi = h.box_center[walls] + h.box_half[walls]
        np.testing.assert_allclose(hi[:, 2], CFG.wall_height, atol=1e-5)
        assert np.all(hi[:, 2] - lo[:, 2] > 0)
        full = np.isclose(lo[:, 2], 0.0, atol=1e-5)
        lintel = np.isclose(lo[:, 2], CFG.door_height, atol=1e-5)
        assert np.all(full | lintel)
        assert full.sum() >= 4
        assert np.all(hi[full, 2] - lo[full, 2] >= 2.4)
        # one lintel per internal door
        assert lintel.sum() == len(h.doors)
        assert np.all(h.box_object[walls] == -1)
        # thin slabs: one horizontal extent is the wall thickness
        thin = np.minimum(hi[:, 0] - lo[:, 0], hi[:, 1] - lo[:, 1])
        np.testing.assert_allclose(thin, CFG.wall_thickness, atol=1e-5)


def test_walls_can_be_taller():
    cfg = HouseConfig(wall_height=3.2)
    h = generate_house(3, cfg)
    w = h.box_is_wall
    np.testing.assert_allclose((h.box_center + h.box_half)[w, 2], 3.2, atol=1e-5)


def test_door_graph_connects_all_rooms(houses):
    for h in houses:
        n = len(h.rooms)
        assert len(h.doors) >= n - 1
        parent = list(range(n))

        def find(i):
            while parent[i] != i:
                i = parent[i]
            return i

        for d in h.doors:
            a, b = d.rooms
            assert 0 <= a < n and 0 <= b < n and a != b
            # the door lies on the wall both rooms share
            ra, rb = h.rooms[a].rect, h.rooms[b].rect
            ax = d.axis
            c = d.center[ax]
            assert {ra[ax], ra[ax + 2]} & {rb[ax], rb[ax + 2]}
            assert any(abs(c - v) < 1e-6 for v in (ra[ax], ra[ax + 2]))
            assert any(abs(c - v) < 1e-6 for v in (rb[ax], rb[ax + 2]))
            along = d.center[1 - ax]
            for r in (ra, rb):
                assert r[1 - ax] + CFG.door_width / 2 <= along + 1e-6 <= r[3 - ax] - CFG.door_width / 2 + 2e-6
            parent[find(a)] = find(b)
        assert len({find(i) for i in range(n)}) == 1, h.seed


def test_a_door_span_that_rounds_to_nothing_still_builds():
    """House 3227's last split leaves exactly a door and its margins: the draw of the door's
    position had a (rounded) negative range and raised; the door now sits in the middle."""
    h = generate_house(3227)
    assert len(h.doors) >= len(h.rooms) - 1
    free, _ = h.nav_grid()
    assert _n_components(free) == 1


def _n_components(free):
    return scipy.ndimage.label(free, structure=FOUR)[1]


def test_nav_grid_is_one_component(prior_houses):
    for h in prior_houses:
        free, origin = h.nav_grid()
        assert free.shape == CFG.grid_shape and free.dtype == bool
        assert origin == (-0.3, -0.3)
        assert _n_components(free) == 1, h.seed


def test_nav_grid_is_one_component_with_dense_furniture():
    """Many objects per room and a weak prior: lots of placements rejected for cutting the floor apart."""
    cfg = HouseConfig(objects_per_room=(5, 8), in_prior_prob=0.5)
    for seed in range(150):
        h = generate_house(seed, cfg)
        assert _n_components(h.nav_grid()[0]) == 1, seed


def test_every_room_has_free_cells(houses, grids):
    cs = CFG.cell_size
    for h, (free, origin) in zip(houses, grids):
        xs = origin[0] + (np.arange(free.shape[0]) + 0.5) * cs
        ys = origin[1] + (np.arange(free.shape[1]) + 0.5) * cs
        for r in h.rooms:
            x0, y0, x1, y1 = r.rect
            inside = ((xs > x0) & (xs < x1))[:, None] & ((ys > y0) & (ys < y1))[None, :]
            # a decent patch of floor, not a lone cell
            assert (free & inside).sum() >= 20, (h.seed, r)


def test_nav_grid_blocks_walls_and_outside(houses, grids):
    cs = CFG.cell_size
    for h, (free, origin) in zip(houses[:10], grids[:10]):
        W, D = h.size
        xs = origin[0] + (np.arange(free.shape[0]) + 0.5) * cs
        ys = origin[1] + (np.arange(free.shape[1]) + 0.5) * cs
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        # dilated outer walls: nothing within agent_radius + half the thickness of the outer wall line
        m = CFG.agent_radius + CFG.wall_thickness / 2
        near_outer = (X < m - 1e-6) | (Y < m - 1e-6) | (X > W - m + 1e-6) | (Y > D - m + 1e-6)
        assert not np.any(free & near_outer), h.seed
        for i in np.flatnonzero(h.box_is_wall):
            c, hf = h.box_center[i], h.box_half[i]
            if c[2] - hf[2] > 1.0:  # lintels do not block
                continue
            inside = (np.abs(X - c[0]) <= hf[0]) & (np.abs(Y - c[1]) <= hf[1])
            assert not np.any(free & inside)


def test_doors_are_passable(houses, grids):
    cs = CFG.cell_size
    for h, (free, origin) in zip(houses, grids):
        for d in h.doors:
            i, j = (int(np.floor((d.center[k] - origin[k]) / cs)) for k in range(2))
            assert free[i, j] or free[i, j - 1] or free[i - 1, j] or free[i - 1, j - 1], (h.seed, d)


# ---------------------------------------------------------------------------
# Objects
# ---------------------------------------------------------------------------


def test_objects_records_match_boxes(houses):
    for h in houses:
        assert len(h.objects) > 0
        seen = []
        for o in h.objects:
            assert o.kind in catalogue.KIND_INDEX and o.color in COLORS
            kind = OBJECT_KINDS[catalogue.KIND_INDEX[o.kind]]
            assert len(o.boxes) == len(kind.parts)
            assert np.all(h.box_object[list(o.boxes)] == o.index)
            assert not np.any(h.box_is_wall[list(o.boxes)])
            lo = (h.box_center[list(o.boxes)] - h.box_half[list(o.boxes)]).min(0)
            hi = (h.box_center[list(o.boxes)] + h.box_half[list(o.boxes)]).max(0)
            np.testing.assert_allclose(np.r_[lo, hi], o.aabb, atol=1e-5)
            seen += o.boxes
        assert sorted(seen) == sorted(np.flatnonzero(~h.box_is_wall).tolist())
        assert [o.index for o in h.objects] == list(range(len(h.objects)))


def _aabbs(h):
    return np.array([o.aabb for o in h.objects], float).reshape(-1, 6)


def _pairwise_overlap(a, b, tol=TOUCH):
    """[i, j]: boxes a[i] and b[j] share a positive volume (overlap > tol on all three axes)."""
    lo = np.maximum(a[:, None, :3], b[None, :, :3])
    hi = np.minimum(a[:, None, 3:], b[None, :, 3:])
    return np.all(hi - lo > tol, axis=-1)


def test_overlap_helper():
    a = np.array([[0, 0, 0, 1, 1, 1.0]])
    assert _pairwise_overlap(a, a)[0, 0]
    assert not _pairwise_overlap(a, a + [1, 0, 0, 1, 0, 0])[0, 0]  # sharing a face
    assert not _pairwise_overlap(a, a + [0, 0, 1 - 5e-5, 0, 0, 1 - 5e-5])[0, 0]  # touching within TOUCH
    assert _pairwise_overlap(a, a + [0.5, 0.5, 0.5, 0.5, 0.5, 0.5])[0, 0]


def test_objects_never_overlap(prior_houses):
    n_pairs = n_touching = 0
    for h in prior_houses:
        a = _aabbs(h)
        hit = np.triu(_pairwise_overlap(a, a), 1)
        assert not hit.any(), (h.seed, [(h.objects[i], h.objects[j]) for i, j in np.argwhere(hit)[:2]])
        n_pairs += len(a) * (len(a) - 1) // 2
        n_touching += np.triu(_pairwise_overlap(a, a, tol=-TOUCH), 1).sum()
    assert n_pairs > 10000 and n_touching > 0  # objects on surfaces touch their support


def test_objects_do_not_intersect_walls(prior_houses):
    for h in prior_houses:
        walls = np.array(_wall_boxes(h), float)
        hit = _pairwise_overlap(_aabbs(h), walls)
        assert not hit.any(), (h.seed, [(h.objects[i], walls[j]) for i, j in np.argwhere(hit)[:2]])
        # and no single object box either (a finer check than the aabb)
        obj = ~h.box_is_wall
        boxes = np.concatenate([h.box_center - h.box_half, h.box_center + h.box_half], 1).astype(float)
        assert not _pairwise_overlap(boxes[obj], walls).any()


def test_objects_inside_house_and_their_room(houses):
    for h in houses:
        bx0, by0, bx1, by1 = h.bounds
        for o in h.objects:
            x0, y0, z0, x1, y1, z1 = o.aabb
            assert bx0 <= x0 < x1 <= bx1 and by0 <= y0 < y1 <= by1, (h.seed, o)
            assert 0.0 <= z0 + 1e-6 and z1 <= CFG.wall_height + 1e-6, (h.seed, o)
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            rx0, ry0, rx1, ry1 = h.rooms[o.room].rect
            assert rx0 <= cx <= rx1 and ry0 <= cy <= ry1, (h.seed, o)
            assert h.room_at(cx, cy) == o.room
            # wholly inside the room's interior (between the wall faces)
            t = CFG.wall_thickness / 2
            assert rx0 + t - 1e-4 <= x0 and x1 <= rx1 - t + 1e-4 and ry0 + t - 1e-4 <= y0 and y1 <= ry1 - t + 1e-4


def test_objects_stand_on_something(houses):
    kinds = {k.name: k for k in OBJECT_KINDS}
    for h in houses:
        for o in h.objects:
            k = kinds[o.kind]
            if o.support >= 0:
                assert k.placement == catalogue.ON
                assert kinds[h.objects[o.support].kind].surface
            elif k.placement == catalogue.FLOOR:
                assert abs(o.aabb[2]) < 1e-5
            else:
                assert k.placement == catalogue.WALL and o.aabb[2] > 0.5


def test_room_type_priors(prior_houses):
    where = collections.defaultdict(collections.Counter)
    in_prior = total = 0
    for h in prior_houses:
        for o in h.objects:
            rt = h.rooms[o.room].type
            where[o.kind][rt] += 1
            kind = OBJECT_KINDS[catalogue.KIND_INDEX[o.kind]]
            in_prior += rt in kind.rooms
            total += 1
    for kind, room in [("refrigerator", "kitchen"), ("bed", "bedroom"), ("toilet", "bathroom"),
                       ("bathtub", "bathroom"), ("treadmill", "gym"), ("sofa", "living_room")]:
        c = where[kind]
        assert sum(c.values()) >= 10, (kind, c)
        assert c[room] > 0.5 * sum(c.values()), (kind, c)
    assert in_prior > 0.75 * total
    # without the prior, kinds are drawn from the whole catalogue
    assert len(where) >= 50


def test_no_prior_spreads_objects():
    cfg = HouseConfig(in_prior_prob=0.0)
    rooms = collections.Counter()
    for seed in range(40):
        h = generate_house(seed, cfg)
        rooms.update(h.rooms[o.room].type for o in h.objects if o.kind in ("refrigerator", "oven", "dishwasher"))
    assert sum(rooms.values()) >= 5 and rooms["kitchen"] < 0.5 * sum(rooms.values()), rooms


# ---------------------------------------------------------------------------
# Relations
# ---------------------------------------------------------------------------


def test_relations_ground_truth(houses):
    counts = collections.Counter()
    for h in houses:
        rels = set(h.relations)
        assert len(rels) == len(h.relations)
        objs = h.objects
        for a, rel, b in h.relations:
            assert rel in RELATIONS and a != b
            counts[rel] += 1
            A, B = objs[a], objs[b]
            assert A.room == B.room
            if rel == "on":
                assert A.support == B.index
                assert abs(A.aabb[2] - B.aabb[5]) < 1e-4
                cx, cy = (A.aabb[0] + A.aabb[3]) / 2, (A.aabb[1] + A.aabb[4]) / 2
                assert B.aabb[0] <= cx <= B.aabb[3] and B.aabb[1] <= cy <= B.aabb[4]
            elif rel == "above":
                assert (b, "below", a) in rels
                assert A.aabb[2] >= B.aabb[5] - 1e-4
            elif rel == "below":
                assert (b, "above", a) in rels
                assert A.aabb[5] <= B.aabb[2] + 1e-4
            else:
                assert (b, "next_to", a) in rels
                assert A.support < 0 and B.support < 0
        # every supported object has its "on" relation
        for o in objs:
            if o.support >= 0:
                assert (o.index, "on", o.support) in rels
    assert all(counts[r] > 0 for r in RELATIONS), counts


def _placement(o):
    return OBJECT_KINDS[catalogue.KIND_INDEX[o.kind]].placement


def _footprint_gap(a, b):
    gx = max(a[0], b[0]) - min(a[3], b[3])
    gy = max(a[1], b[1]) - min(a[4], b[4])
    return float(np.hypot(max(gx, 0.0), max(gy, 0.0)))


def test_next_to_is_complete(houses):
    """Floor objects of one room whose footprints are closer than NEXT_TO_GAP are next to each other, others not."""
    from mindjax.scenes.generator import NEXT_TO_GAP

    n_near = 0
    for h in houses:
        rels = set(h.relations)
        floor = [o for o in h.objects if o.support < 0 and _placement(o) == catalogue.FLOOR]
        for a, b in itertools.combinations(floor, 2):
            near = (a.index, "next_to", b.index) in rels
            assert near == ((b.index, "next_to", a.index) in rels)
            gap = _footprint_gap(a.aabb, b.aabb)
            if a.room != b.room:
                assert not near
            elif gap < NEXT_TO_GAP - 1e-6:
                assert near, (h.seed, a, b, gap)
                n_near += 1
            elif gap > NEXT_TO_GAP + 1e-6:
                assert not near, (h.seed, a, b, gap)
        for o in h.objects:
            if not (o.support < 0 and _placement(o) == catalogue.FLOOR):
                assert not any(r[1] == "next_to" and o.index in (r[0], r[2]) for r in rels), (h.seed, o)
    assert n_near > 50


# ---------------------------------------------------------------------------
# Exports
# ---------------------------------------------------------------------------


def test_mjcf_matches_house(houses):
    for h in houses:
        _check_mjcf(h)


def _check_mjcf(h):
    m = mujoco.MjModel.from_xml_string(h.to_mjcf())
    assert m.ngeom == h.n_boxes + 2
    for name in ("floor", "ceiling"):
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name) >= 0
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"box_{i}") for i in range(h.n_boxes)]
    assert min(ids) >= 0 and len(set(ids)) == h.n_boxes
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"box_{h.n_boxes}") == -1
    assert np.all(m.geom_type[ids] == mujoco.mjtGeom.mjGEOM_BOX)
    np.testing.assert_allclose(m.geom_size[ids], h.box_half, atol=1e-5)
    np.testing.assert_allclose(m.geom_pos[ids], h.box_center, atol=1e-5)
    np.testing.assert_allclose(m.geom_rgba[ids], h.box_rgba, atol=1e-5)
    # the floor's top is at z = 0 and covers the house; the ceiling sits on the walls
    f = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    c = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ceiling")
    assert m.geom_pos[f][2] + m.geom_size[f][2] == pytest.approx(0.0, abs=1e-6)
    assert m.geom_pos[c][2] - m.geom_size[c][2] == pytest.approx(CFG.wall_height, abs=1e-6)
    x0, y0, x1, y1 = h.bounds
    assert m.geom_pos[f][0] - m.geom_size[f][0] == pytest.approx(x0, abs=1e-5)
    assert m.geom_pos[f][1] + m.geom_size[f][1] == pytest.approx(y1, abs=1e-5)


def test_to_arrays_padding(houses):
    h = houses[5]
    n = h.n_boxes
    B = n + 17
    a = h.to_arrays(B)
    assert a.max_boxes == B
    assert a.box_center.shape == (B, 3) and a.box_half.shape == (B, 3) and a.box_rgba.shape == (B, 4)
    assert a.box_is_wall.shape == a.box_object.shape == a.box_mask.shape == (B,)
    assert a.box_center.dtype == np.float32 and a.box_object.dtype == np.int32 and a.box_mask.dtype == bool
    assert int(a.box_mask.sum()) == n == int(a.n_boxes)
    assert np.all(a.box_mask[:n]) and not np.any(a.box_mask[n:])
    np.testing.assert_array_equal(a.box_center[:n], h.box_center)
    np.testing.assert_array_equal(a.box_half[:n], h.box_half)
    np.testing.assert_array_equal(a.box_rgba[:n], h.box_rgba)
    np.testing.assert_array_equal(a.box_is_wall[:n], h.box_is_wall)
    np.testing.assert_array_equal(a.box_object[:n], h.box_object)
    np.testing.assert_array_equal(a.box_center[n:, 2], PARK_Z)
    assert not np.any(a.box_is_wall[n:]) and np.all(a.box_object[n:] == -1)
    assert np.all(a.box_center[n:, 2] + a.box_half[n:, 2] < -100)
    # rooms padded to max_rooms
    R = CFG.max_rooms
    assert a.room_rect.shape == (R, 4) and a.room_type.shape == (R,)
    assert int(a.room_mask.sum()) == len(h.rooms)
    for r in h.rooms:
        assert ROOM_TYPES[a.room_type[r.index]] == r.type
        np.testing.assert_allclose(a.room_rect[r.index], r.rect, atol=1e-5)
    assert np.all(a.room_type[len(h.rooms):] == -1)
    free, origin = h.nav_grid()
    np.testing.assert_array_equal(a.free, free)
    np.testing.assert_allclose(a.grid_origin, origin)
    assert float(a.cell_size) == pytest.approx(CFG.cell_size)
    assert float(a.wall_height) == pytest.approx(CFG.wall_height)
    np.testing.assert_allclose(a.bounds, h.bounds, atol=1e-6)
    # exactly fitting is fine
    assert int(h.to_arrays(n).box_mask.sum()) == n


def test_to_arrays_over_budget(houses):
    h = houses[2]
    n = h.n_boxes
    with pytest.raises(ValueError) as e:
        h.to_arrays(n - 1)
    msg = str(e.value)
    assert re.search(r"\b1 over\b", msg), msg
    assert str(n) in msg and str(n - 1) in msg
    with pytest.raises(ValueError) as e:
        h.to_arrays(n - 5)
    assert re.search(r"\b5 over\b", str(e.value)), str(e.value)


def test_to_arrays_same_shapes_across_houses(houses):
    B = max(h.n_boxes for h in houses[:6])
    shapes = {tuple(x.shape for x in _flat(h.to_arrays(B))) for h in houses[:6]}
    assert len(shapes) == 1


def _flat(a):
    return [getattr(a, f.name) for f in dataclasses.fields(a)]


# ---------------------------------------------------------------------------
# HouseConfig validation
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(min_room_size=-1.0), "min_room_size"),
        (dict(max_extent=-5.0), "max_extent"),
        (dict(wall_thickness=-0.1), "wall_thickness"),
        (dict(door_width=-1.0), "door_width"),
        (dict(door_height=-2.0), "door_height"),
        (dict(cell_size=-0.1), "cell_size"),
        (dict(agent_radius=-0.2), "agent_radius"),
        (dict(wall_height=-2.7), "wall_height"),
        (dict(min_rooms=0), "min_rooms"),
        (dict(min_rooms=-2), "min_rooms"),
        (dict(min_rooms=5, max_rooms=3), "max_rooms"),
        (dict(room_types=("kitchen", "castle") + ROOM_TYPES), "room_types"),
        (dict(room_types=()), "room_types"),
        (dict(room_types=ROOM_TYPES[:3]), "room_types"),  # fewer types than max_rooms
        (dict(wall_height=2.3), "wall_height"),
        (dict(door_height=2.8), "door_height"),
        (dict(objects_per_room=(3, 1)), "objects_per_room"),
        (dict(on_top_prob=1.5), "on_top_prob"),
        (dict(max_extent=5.0), "max_extent"),
    ],
)
def test_config_validation(kwargs, field):
    with pytest.raises(ValueError, match=rf"HouseConfig\.{field}\b"):
        HouseConfig(**kwargs)


def test_config_accepts_valid_variants():
    HouseConfig(wall_height=2.4)
    cfg = HouseConfig(min_rooms=3, max_rooms=3, room_types=ROOM_TYPES[:3], max_extent=12.0)
    h = generate_house(1, cfg)
    assert len(h.rooms) == 3 and {r.type for r in h.rooms} == set(ROOM_TYPES[:3])
    assert cfg.grid_shape == (120, 120)
    free, _ = h.nav_grid()
    assert free.shape == (120, 120)
    with pytest.raises(TypeError):
        generate_house(1, config={"min_rooms": 2})
