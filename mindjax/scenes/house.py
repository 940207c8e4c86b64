"""Houses: the rooms, doors, objects and boxes one procedural house holds, its navigation grid,
and its exports.

A House is plain NumPy, built once per house outside jit (`mindjax.scenes.generator.generate_house`
draws one from a seed); it is exported to MuJoCo (`House.to_mjcf`) and to a padded pytree
(`House.to_arrays`) that the simulator consumes.
"""

from __future__ import annotations

import dataclasses
import hashlib

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.scenes import navigation
from mindjax.scenes.arrays import PARK_Z, SceneArrays
from mindjax.scenes.catalogue import ROOM_TYPES
from mindjax.scenes.config import AGENT_TOP, HouseConfig

GRID_PAD = 0.3  # m between the grid corner and the house's outer wall line
RELATIONS = ("on", "above", "below", "next_to")  # the relations of House.relations, in their sort order


@dataclasses.dataclass(frozen=True)
class Room:
    index: int
    type: str
    rect: tuple[float, float, float, float]  # x0, y0, x1, y1 between wall centre lines

    @property
    def center(self) -> tuple[float, float]:
        return (self.rect[0] + self.rect[2]) / 2, (self.rect[1] + self.rect[3]) / 2


@dataclasses.dataclass(frozen=True)
class Door:
    rooms: tuple[int, int]
    center: tuple[float, float]
    axis: int  # 0: the wall runs along y (door in a wall x = const); 1: runs along x


@dataclasses.dataclass(frozen=True)
class HouseObject:
    index: int
    kind: str
    color: str
    room: int
    boxes: tuple[int, ...]  # indices into House.box_*
    aabb: tuple[float, float, float, float, float, float]  # x0, y0, z0, x1, y1, z1
    support: int  # index of the object it stands on, -1 for floor/wall objects


@dataclasses.dataclass(frozen=True, eq=False)
class House:
    seed: int
    config: HouseConfig
    size: tuple[float, float]  # W, D: the outer wall lines are x in [0, W], y in [0, D]
    rooms: tuple[Room, ...]
    doors: tuple[Door, ...]
    objects: tuple[HouseObject, ...]
    relations: tuple[tuple[int, str, int], ...]  # (subject, relation, reference): "<subject> is <rel> the <reference>"
    box_center: np.ndarray  # (N, 3) float32
    box_half: np.ndarray  # (N, 3) float32
    box_rgba: np.ndarray  # (N, 4) float32
    box_is_wall: np.ndarray  # (N,) bool
    box_object: np.ndarray  # (N,) int32

    @property
    def n_boxes(self) -> int:
        return int(self.box_center.shape[0])

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        t = self.config.wall_thickness / 2
        return -t, -t, self.size[0] + t, self.size[1] + t

    def room_at(self, x: float, y: float) -> int:
        """Index of the room whose rectangle holds (x, y), or -1."""
        for r in self.rooms:
            x0, y0, x1, y1 = r.rect
            if x0 <= x < x1 and y0 <= y < y1:
                return r.index
        return -1

    def fingerprint(self) -> str:
        """sha256 over every array and record of the house (bitwise identity check)."""
        h = hashlib.sha256()
        for a in (self.box_center, self.box_half, self.box_rgba, self.box_is_wall, self.box_object):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(repr((self.size, self.rooms, self.doors, self.objects, self.relations)).encode())
        return h.hexdigest()

    # -- navigation -----------------------------------------------------------------

    def nav_grid(self) -> tuple[np.ndarray, tuple[float, float]]:
        """(free, origin): the occupancy grid of the free floor, obstacles dilated by the agent radius."""
        origin = (-GRID_PAD, -GRID_PAD)
        free = navigation.occupancy_grid(
            self.box_center, self.box_half, (0.0, 0.0, self.size[0], self.size[1]), origin,
            self.config.cell_size, self.config.grid_shape, self.config.agent_radius, AGENT_TOP,
        )
        return free, origin

    def free_points(self) -> np.ndarray:
        """(N, 2) world coordinates of the centres of the free navigation-grid cells."""
        free, origin = self.nav_grid()
        return np.asarray(origin) + (np.argwhere(free) + 0.5) * self.config.cell_size

    def reachable_points(self) -> np.ndarray:
        """(N, 2) centres of the free cells of the largest connected free region: any two of them
        are joined by a path the agent fits along (`free_points` may hold cut-off pockets)."""
        from scipy import ndimage

        free, origin = self.nav_grid()
        labels, n = ndimage.label(free)
        if n == 0:
            raise ValueError(f"house {self.seed}: no free navigation cell")
        biggest = 1 + int(np.argmax(ndimage.sum(free, labels, index=np.arange(1, n + 1))))
        return np.asarray(origin) + (np.argwhere(labels == biggest) + 0.5) * self.config.cell_size

    def random_poses(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n, 3) float32 start poses (x, y, yaw): centres of reachable free cells
        (`reachable_points`), each with a uniform heading in [-pi, pi)."""
        pts = self.reachable_points()
        xy = pts[rng.integers(len(pts), size=n)]
        return np.concatenate([xy, rng.uniform(-np.pi, np.pi, (n, 1))], axis=1).astype(np.float32)

    # -- export -----------------------------------------------------------------------

    def to_mjcf(self) -> str:
        """An MJCF of the house: floor, ceiling and every box (geom "box_<i>") with its colour."""
        x0, y0, x1, y1 = self.bounds
        cx, cy, hx, hy = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2, (y1 - y0) / 2
        h = self.config.wall_height
        f = lambda v: " ".join(f"{float(a):.6g}" for a in v)  # noqa: E731
        lines = [
            f'<mujoco model="mindjax_house_{self.seed}">',
            '  <option gravity="0 0 0"/>',
            '  <visual><global offwidth="640" offheight="480"/></visual>',
            "  <worldbody>",
            '    <light pos="{} {} {}" dir="0 0 -1" directional="true"/>'.format(cx, cy, h + 5),
            f'    <geom name="floor" type="box" pos="{cx:.6g} {cy:.6g} -0.05" size="{hx:.6g} {hy:.6g} 0.05" rgba="0.6 0.55 0.5 1"/>',
            f'    <geom name="ceiling" type="box" pos="{cx:.6g} {cy:.6g} {h + 0.05:.6g}" size="{hx:.6g} {hy:.6g} 0.05" rgba="0.95 0.95 0.95 1"/>',
        ]
        for i in range(self.n_boxes):
            lines.append(
                f'    <geom name="box_{i}" type="box" pos="{f(self.box_center[i])}" '
                f'size="{f(self.box_half[i])}" rgba="{f(self.box_rgba[i])}"/>'
            )
        lines += ["  </worldbody>", "</mujoco>", ""]
        return "\n".join(lines)

    def to_arrays(self, max_boxes: int) -> SceneArrays:
        """The house as a padded SceneArrays pytree with room for `max_boxes` boxes."""
        n = self.n_boxes
        if n > max_boxes:
            raise ValueError(
                f"house (seed {self.seed}) has {n} boxes, {n - max_boxes} over the budget max_boxes={max_boxes}"
            )
        pad = max_boxes - n
        center = np.concatenate([self.box_center, np.tile([[0.0, 0.0, PARK_Z]], (pad, 1))]).astype(np.float32)
        half = np.concatenate([self.box_half, np.full((pad, 3), 0.01)]).astype(np.float32)
        rgba = np.concatenate([self.box_rgba, np.zeros((pad, 4))]).astype(np.float32)
        is_wall = np.concatenate([self.box_is_wall, np.zeros(pad, bool)])
        obj = np.concatenate([self.box_object, np.full(pad, -1)]).astype(np.int32)
        mask = np.arange(max_boxes) < n
        R = self.config.max_rooms
        rect = np.zeros((R, 4), np.float32)
        rtype = np.full(R, -1, np.int32)
        for r in self.rooms:
            rect[r.index] = r.rect
            rtype[r.index] = ROOM_TYPES.index(r.type)
        free, origin = self.nav_grid()
        arrays = SceneArrays(
            box_center=center, box_half=half, box_rgba=rgba, box_is_wall=is_wall, box_object=obj,
            box_mask=mask, room_rect=rect, room_type=rtype, room_mask=rtype >= 0,
            bounds=np.asarray(self.bounds, np.float32),
            wall_height=np.float32(self.config.wall_height),
            free=free, grid_origin=np.asarray(origin, np.float32),
            cell_size=np.float32(self.config.cell_size), n_boxes=np.int32(n),
        )
        return jax.tree_util.tree_map(jnp.asarray, arrays)


__all__ = ["House", "HouseObject", "Room", "Door", "RELATIONS"]
