"""The procedural house generator: a floor plan partitioned into rooms, walls with doorways,
and furniture placed with room-type priors.

    house = generate_house(seed, HouseConfig())   # a House (mindjax.scenes.house)

Plain NumPy, run once per house (outside jit); the same seed and config give a bitwise-identical
house. The floor plan is a binary space partition of a rectangle, with one doorway in the wall of
each split; furniture stands on the floor, hangs on a wall or stands on another object's surface.
"""

from __future__ import annotations

import numpy as np

from mindjax.scenes import navigation
from mindjax.scenes.catalogue import COLOR_NAMES, COLORS, FLOOR, OBJECT_KINDS, ON, WALL, ObjectKind
from mindjax.scenes.config import AGENT_TOP, HouseConfig
from mindjax.scenes.house import GRID_PAD, RELATIONS, Door, House, HouseObject, Room

WALL_RGBA = (0.9, 0.9, 0.88, 1.0)  # walls' MJCF colour; the camera paints them by room style
NEXT_TO_GAP = 0.6  # m, floor objects closer than this (footprint gap) are "next to" each other


class _Retry(Exception):
    """The floor plan drawn for this attempt cannot hold doors; draw another."""


def generate_house(seed: int, config: HouseConfig = HouseConfig()) -> House:
    """A procedural house; the same seed and config give a bitwise-identical house."""
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer (got {seed!r})")
    if not isinstance(config, HouseConfig):
        raise TypeError(f"config must be a HouseConfig (got {type(config).__name__})")
    for attempt in range(100):
        rng = np.random.default_rng([int(seed), attempt])
        try:
            return _generate(int(seed), config, rng)
        except _Retry:
            continue
    raise RuntimeError(f"could not lay out a house for seed {seed} with {config}")


def _generate(seed: int, cfg: HouseConfig, rng: np.random.Generator) -> House:
    n_rooms = int(rng.integers(cfg.min_rooms, cfg.max_rooms + 1))
    rects, splits = _floor_plan(n_rooms, cfg, rng)
    types = rng.choice(len(cfg.room_types), size=len(rects), replace=False)
    rooms = tuple(Room(i, cfg.room_types[t], tuple(float(v) for v in r)) for i, (r, t) in enumerate(zip(rects, types)))
    W = max(r.rect[2] for r in rooms)
    D = max(r.rect[3] for r in rooms)
    builder = _Builder(cfg, rooms, (W, D), rng)
    builder.add_outer_walls()
    for split in splits:
        builder.add_split_wall(*split)
    builder.furnish()
    return builder.build(seed)


def _floor_plan(n_rooms, cfg: HouseConfig, rng):
    """Binary space partition of a rectangle into n_rooms rooms; returns rects and split lines."""
    area = sum(rng.uniform(12.0, 22.0) for _ in range(n_rooms))
    aspect = rng.uniform(0.75, 1.35)
    limit = cfg.max_extent - 2 * GRID_PAD - cfg.wall_thickness
    W = float(np.clip(np.sqrt(area * aspect), cfg.min_room_size, limit))
    D = float(np.clip(area / W, cfg.min_room_size, limit))
    W, D = round(W, 2), round(D, 2)
    rects = [(0.0, 0.0, W, D)]
    splits = []  # (axis, coordinate, lo, hi): wall at x = c (axis 0) or y = c (axis 1), spanning [lo, hi]
    m = cfg.min_room_size
    while len(rects) < n_rooms:
        # split the largest room that can be split, along its longer side
        order = sorted(range(len(rects)), key=lambda i: -(rects[i][2] - rects[i][0]) * (rects[i][3] - rects[i][1]))
        for i in order:
            x0, y0, x1, y1 = rects[i]
            w, d = x1 - x0, y1 - y0
            axis = 0 if w >= d else 1
            length = w if axis == 0 else d
            if length >= 2 * m:
                break
        else:
            raise _Retry()
        lo = (x0, y0)[axis] + m
        hi = (x1, y1)[axis] - m
        mid = ((x0, y0)[axis] + (x1, y1)[axis]) / 2
        c = round(float(np.clip(mid + rng.uniform(-0.2, 0.2) * length, lo, hi)), 2)
        if axis == 0:
            a, b = (x0, y0, c, y1), (c, y0, x1, y1)
            splits.append((0, c, y0, y1))
        else:
            a, b = (x0, y0, x1, c), (x0, c, x1, y1)
            splits.append((1, c, x0, x1))
        rects[i:i + 1] = [a, b]
    return rects, splits


def _overlap(a0, a1, b0, b1):
    return max(a0, b0), min(a1, b1)


class _Builder:
    """Accumulates boxes and objects for one house."""

    DOOR_MARGIN = 0.45  # m between a door's side and a perpendicular wall line
    DOOR_CLEAR = 0.9  # m in front of a door kept free of furniture

    def __init__(self, cfg: HouseConfig, rooms, size, rng):
        self.cfg, self.rooms, self.size, self.rng = cfg, rooms, size, rng
        self.center, self.half, self.rgba, self.is_wall, self.obj = [], [], [], [], []
        self.doors: list[Door] = []
        self.objects: list[HouseObject] = []
        self.keep_clear: list[tuple[float, float, float, float]] = []  # door zones (x0, y0, x1, y1)

    def _box(self, lo, hi, rgba, is_wall, obj=-1):
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        self.center.append((lo + hi) / 2)
        self.half.append((hi - lo) / 2)
        self.rgba.append(rgba)
        self.is_wall.append(is_wall)
        self.obj.append(obj)
        return len(self.center) - 1

    def _wall(self, axis, c, lo, hi, z0=0.0, z1=None):
        """A wall piece on the line x = c (axis 0) or y = c (axis 1), from lo to hi along it."""
        if hi - lo <= 1e-6:
            return
        t = self.cfg.wall_thickness / 2
        z1 = self.cfg.wall_height if z1 is None else z1
        if axis == 0:
            self._box((c - t, lo, z0), (c + t, hi, z1), WALL_RGBA, True)
        else:
            self._box((lo, c - t, z0), (hi, c + t, z1), WALL_RGBA, True)

    def add_outer_walls(self):
        W, D = self.size
        t = self.cfg.wall_thickness / 2
        self._wall(0, 0.0, -t, D + t)
        self._wall(0, W, -t, D + t)
        self._wall(1, 0.0, t, W - t)
        self._wall(1, D, t, W - t)

    def add_split_wall(self, axis, c, lo, hi):
        """The wall of one BSP split, with one doorway joining a room on each side."""
        cfg = self.cfg
        side_a = [r for r in self.rooms if abs(r.rect[2 + axis] - c) < 1e-6]  # rooms ending at c
        side_b = [r for r in self.rooms if abs(r.rect[axis] - c) < 1e-6]  # rooms starting at c
        other = 1 - axis
        need = cfg.door_width + 2 * self.DOOR_MARGIN
        pairs = []
        for ra in side_a:
            for rb in side_b:
                s0, s1 = _overlap(ra.rect[other], ra.rect[other + 2], rb.rect[other], rb.rect[other + 2])
                s0, s1 = max(s0, lo), min(s1, hi)
                if s1 - s0 >= need:
                    pairs.append((ra.index, rb.index, s0, s1))
        if not pairs:
            raise _Retry()
        ia, ib, s0, s1 = pairs[int(self.rng.integers(len(pairs)))]
        half_door = cfg.door_width / 2
        lo_mid, hi_mid = s0 + self.DOOR_MARGIN + half_door, s1 - self.DOOR_MARGIN - half_door
        # s1 - s0 >= need, but the two sums can round to hi_mid a hair below lo_mid (house 3227)
        mid = round(float(self.rng.uniform(lo_mid, max(hi_mid, lo_mid))), 2)
        d0, d1 = mid - half_door, mid + half_door
        self._wall(axis, c, lo, d0)
        self._wall(axis, c, d1, hi)
        self._wall(axis, c, d0, d1, z0=cfg.door_height)  # lintel
        center = (c, mid) if axis == 0 else (mid, c)
        self.doors.append(Door((ia, ib), center, axis))
        k = self.DOOR_CLEAR
        if axis == 0:
            self.keep_clear.append((c - k, d0 - 0.1, c + k, d1 + 0.1))
        else:
            self.keep_clear.append((d0 - 0.1, c - k, d1 + 0.1, c + k))

    # -- furniture --------------------------------------------------------------------

    def _uniform(self, lo, hi):
        """A uniform draw in [lo, hi], or nan when the interval is empty (the object does not fit)."""
        return float(self.rng.uniform(lo, hi)) if hi >= lo else float("nan")

    def _kinds_for(self, room_type, placement):
        cands = [k for k in OBJECT_KINDS if k.placement == placement]
        prior = [k for k in cands if room_type in k.rooms]
        if prior and self.rng.random() < self.cfg.in_prior_prob:
            return prior
        return cands

    def furnish(self):
        cfg = self.cfg
        self._free = self._grid_free()
        for room in self.rooms:
            n = int(self.rng.integers(cfg.objects_per_room[0], cfg.objects_per_room[1] + 1))
            used_kinds: set[str] = set()
            for _ in range(n):
                placement = FLOOR if self.rng.random() < 0.78 else WALL
                kinds = [k for k in self._kinds_for(room.type, placement) if k.name not in used_kinds]
                if not kinds:
                    continue
                kind = kinds[int(self.rng.integers(len(kinds)))]
                placed = self._place_floor(room, kind) if placement == FLOOR else self._place_wall(room, kind)
                if placed is not None:
                    used_kinds.add(kind.name)
                    if kind.surface and self.rng.random() < cfg.on_top_prob:
                        small = [k for k in self._kinds_for(room.type, ON) if k.name not in used_kinds]
                        if small:
                            sk = small[int(self.rng.integers(len(small)))]
                            if self._place_on(room, placed, sk) is not None:
                                used_kinds.add(sk.name)

    def _grid_free(self, extra=None):
        # float32, exactly as the House stores its boxes, so this grid is the house's nav_grid()
        c = np.asarray(self.center + ([extra[0]] if extra else []), np.float32).reshape(-1, 3)
        h = np.asarray(self.half + ([extra[1]] if extra else []), np.float32).reshape(-1, 3)
        return navigation.occupancy_grid(
            c, h, (0.0, 0.0, *self.size), (-GRID_PAD, -GRID_PAD), self.cfg.cell_size,
            self.cfg.grid_shape, self.cfg.agent_radius, AGENT_TOP,
        )

    @staticmethod
    def _parts_world(kind: ObjectKind, x, y, z, rot):
        """World-space (lo, hi) of each part for an object at (x, y, z) turned by rot * 90 degrees."""
        out = []
        for cx, cy, cz, hx, hy, hz, _ in kind.parts:
            for _ in range(rot):
                cx, cy, hx, hy = -cy, cx, hy, hx  # +90 degrees about z
            lo = np.array([x + cx - hx, y + cy - hy, z + cz - hz])
            hi = np.array([x + cx + hx, y + cy + hy, z + cz + hz])
            out.append((lo, hi))
        return out

    def _footprint(self, parts, grow=0.0):
        lo = np.min([p[0] for p in parts], axis=0)
        hi = np.max([p[1] for p in parts], axis=0)
        return lo[0] - grow, lo[1] - grow, hi[0] + grow, hi[1] + grow

    @staticmethod
    def _rect_hit(a, b):
        return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]

    def _interior(self, room):
        t = self.cfg.wall_thickness / 2
        x0, y0, x1, y1 = room.rect
        return x0 + t, y0 + t, x1 - t, y1 - t

    def _commit(self, room, kind, parts, support=-1):
        idx = len(self.objects)
        color = COLOR_NAMES[int(self.rng.integers(len(COLOR_NAMES)))]
        rgb = np.asarray(COLORS[color])
        boxes = []
        for (lo, hi), part in zip(parts, kind.parts):
            shade = part[6]
            col = np.clip(rgb * shade if shade <= 1 else rgb + (1 - rgb) * (shade - 1), 0, 1)
            boxes.append(self._box(lo, hi, (*col, 1.0), False, idx))
        lo = np.min([p[0] for p in parts], axis=0)
        hi = np.max([p[1] for p in parts], axis=0)
        obj = HouseObject(idx, kind.name, color, room.index, tuple(boxes),
                          tuple(float(round(v, 6)) for v in (*lo, *hi)), support)
        self.objects.append(obj)
        return obj

    def _blocked(self, fp, room):
        ix0, iy0, ix1, iy1 = self._interior(room)
        if fp[0] < ix0 - 1e-9 or fp[1] < iy0 - 1e-9 or fp[2] > ix1 + 1e-9 or fp[3] > iy1 + 1e-9:
            return True
        if any(self._rect_hit(fp, z) for z in self.keep_clear):
            return True
        for o in self.objects:
            if self._rect_hit(fp, (o.aabb[0] - 0.05, o.aabb[1] - 0.05, o.aabb[3] + 0.05, o.aabb[4] + 0.05)):
                # wall objects hang above floor objects: they clash only if their heights overlap
                if o.aabb[2] < 0.05 + self._pending_top and self._pending_bottom < o.aabb[5]:
                    return True
        return False

    def _keeps_floor_connected(self, parts):
        free = self._free
        for lo, hi in parts:
            # the boxes as the House will store them (float32), so that its nav_grid() keeps one component
            # (occupancy_grid itself skips boxes above AGENT_TOP)
            free = free & navigation.occupancy_grid(
                np.float32((lo + hi) / 2)[None], np.float32((hi - lo) / 2)[None], (-1e9, -1e9, 1e9, 1e9),
                (-GRID_PAD, -GRID_PAD),
                self.cfg.cell_size, self.cfg.grid_shape, self.cfg.agent_radius, AGENT_TOP,
            )
        if navigation.n_components(free) != 1:
            return False
        self._free = free
        return True

    def _place_floor(self, room, kind: ObjectKind):
        hx, hy = kind.half_footprint
        ix0, iy0, ix1, iy1 = self._interior(room)
        self._pending_bottom, self._pending_top = 0.0, kind.height
        for _ in range(30):
            if self.rng.random() < 0.7:  # back against a wall, facing into the room
                side = int(self.rng.integers(4))  # 0: wall y=y1 (rot 0), 1: x=x0, 2: y=y0, 3: x=x1
                rot = side
                ex, ey = (hx, hy) if rot % 2 == 0 else (hy, hx)
                if side == 0:
                    x, y = self._uniform(ix0 + ex, ix1 - ex), iy1 - ey - 0.02
                elif side == 1:
                    x, y = ix0 + ex + 0.02, self._uniform(iy0 + ey, iy1 - ey)
                elif side == 2:
                    x, y = self._uniform(ix0 + ex, ix1 - ex), iy0 + ey + 0.02
                else:
                    x, y = ix1 - ex - 0.02, self._uniform(iy0 + ey, iy1 - ey)
            else:
                rot = int(self.rng.integers(4))
                ex, ey = (hx, hy) if rot % 2 == 0 else (hy, hx)
                m = 0.5
                if ix1 - ix0 < 2 * (ex + m) or iy1 - iy0 < 2 * (ey + m):
                    continue
                x = self._uniform(ix0 + ex + m, ix1 - ex - m)
                y = self._uniform(iy0 + ey + m, iy1 - ey - m)
            if not (np.isfinite(x) and np.isfinite(y)):
                continue
            x, y = round(float(x), 3), round(float(y), 3)
            parts = self._parts_world(kind, x, y, 0.0, rot)
            if self._blocked(self._footprint(parts), room):
                continue
            if not self._keeps_floor_connected(parts):
                continue
            return self._commit(room, kind, parts)
        return None

    def _place_wall(self, room, kind: ObjectKind):
        hx, hy = kind.half_footprint
        ix0, iy0, ix1, iy1 = self._interior(room)
        bottom = kind.mount_z + min(p[2] - p[5] for p in kind.parts)
        top = kind.mount_z + max(p[2] + p[5] for p in kind.parts)
        if top > self.cfg.wall_height - 0.05:
            return None
        self._pending_bottom, self._pending_top = bottom, top
        for _ in range(20):
            side = int(self.rng.integers(4))
            rot = side
            ex, ey = (hx, hy) if rot % 2 == 0 else (hy, hx)
            # prefer hanging over a floor object standing against the same wall
            below = [o for o in self.objects if o.room == room.index and o.support < 0 and o.aabb[5] < bottom - 0.05
                     and self._against(o, side, (ix0, iy0, ix1, iy1))]
            if below and self.rng.random() < 0.6:
                o = below[int(self.rng.integers(len(below)))]
                along = (o.aabb[0] + o.aabb[3]) / 2 if side % 2 == 0 else (o.aabb[1] + o.aabb[4]) / 2
            else:
                along = self._uniform(ix0 + ex, ix1 - ex) if side % 2 == 0 else self._uniform(iy0 + ey, iy1 - ey)
            if not np.isfinite(along):
                continue
            along = round(float(along), 3)
            x, y = {0: (along, iy1 - ey), 1: (ix0 + ex, along), 2: (along, iy0 + ey), 3: (ix1 - ex, along)}[side]
            parts = self._parts_world(kind, x, y, kind.mount_z, rot)
            fp = self._footprint(parts)
            # doors: wall objects may not hang over a doorway
            if any(self._rect_hit(fp, z) for z in self.keep_clear):
                continue
            if self._blocked(fp, room):
                continue
            if bottom < AGENT_TOP and not self._keeps_floor_connected(parts):
                continue
            return self._commit(room, kind, parts)
        return None

    @staticmethod
    def _against(o, side, interior, tol=0.1):
        ix0, iy0, ix1, iy1 = interior
        return {0: abs(o.aabb[4] - iy1) < tol, 1: abs(o.aabb[0] - ix0) < tol,
                2: abs(o.aabb[1] - iy0) < tol, 3: abs(o.aabb[3] - ix1) < tol}[side]

    def _place_on(self, room, surface: HouseObject, kind: ObjectKind):
        hx, hy = kind.half_footprint
        sx0, sy0, _, sx1, sy1, top = surface.aabb
        rot = int(self.rng.integers(4))
        ex, ey = (hx, hy) if rot % 2 == 0 else (hy, hx)
        if sx1 - sx0 < 2 * ex + 0.1 or sy1 - sy0 < 2 * ey + 0.1:
            return None
        x = round(self._uniform(sx0 + ex + 0.05, sx1 - ex - 0.05), 3)
        y = round(self._uniform(sy0 + ey + 0.05, sy1 - ey - 0.05), 3)
        if not (np.isfinite(x) and np.isfinite(y)):
            return None
        parts = self._parts_world(kind, x, y, top, rot)
        if max(p[1][2] for p in parts) > self.cfg.wall_height - 0.05:
            return None
        fp = self._footprint(parts)
        for o in self.objects:  # nothing hangs on the wall right where it would stand
            if o.index != surface.index and self._rect_hit(fp, (o.aabb[0], o.aabb[1], o.aabb[3], o.aabb[4])) \
                    and o.aabb[2] < max(p[1][2] for p in parts) and top < o.aabb[5]:
                return None
        return self._commit(room, kind, parts, support=surface.index)

    # -- relations and output ---------------------------------------------------------

    def relations(self):
        rels = []
        for a in self.objects:
            for b in self.objects:
                if a.index == b.index or a.room != b.room:
                    continue
                ax0, ay0, az0, ax1, ay1, az1 = a.aabb
                bx0, by0, bz0, bx1, by1, bz1 = b.aabb
                ox = min(ax1, bx1) - max(ax0, bx0)
                oy = min(ay1, by1) - max(ay0, by0)
                if a.support == b.index:
                    rels.append((a.index, "on", b.index))
                elif (a.support < 0 and b.support < 0 and az0 > 0.05 and bz0 < 0.05 and az0 >= bz1 - 1e-6
                      and ((ox > 0.05 and oy > -0.5) or (oy > 0.05 and ox > -0.5))):
                    # a hangs on the wall over b, which stands against that wall
                    rels.append((a.index, "above", b.index))
                    rels.append((b.index, "below", a.index))
                if a.support < 0 and b.support < 0 and az0 < 0.05 and bz0 < 0.05 and a.index < b.index:
                    gap = max(-ox, -oy, 0.0) if (ox < 0 or oy < 0) else 0.0
                    if ox < 0 and oy < 0:
                        gap = float(np.hypot(ox, oy))
                    if gap < NEXT_TO_GAP:
                        rels.append((a.index, "next_to", b.index))
                        rels.append((b.index, "next_to", a.index))
        return tuple(sorted(set(rels), key=lambda r: (r[0], RELATIONS.index(r[1]), r[2])))

    def build(self, seed):
        f32 = lambda v, n: np.asarray(v, np.float32).reshape(-1, n)  # noqa: E731
        return House(
            seed=seed, config=self.cfg, size=self.size, rooms=self.rooms, doors=tuple(self.doors),
            objects=tuple(self.objects), relations=self.relations(),
            box_center=f32(self.center, 3), box_half=f32(self.half, 3), box_rgba=f32(self.rgba, 4),
            box_is_wall=np.asarray(self.is_wall, bool), box_object=np.asarray(self.obj, np.int32),
        )


__all__ = ["generate_house"]
