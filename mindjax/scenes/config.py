"""HouseConfig: every knob of the procedural house generator, validated at construction."""

from __future__ import annotations

import dataclasses

from mindjax import checks
from mindjax.scenes.catalogue import ROOM_TYPES

# The agent's body as the navigation grid and the physics both see it.
AGENT_RADIUS = 0.2  # m, radius of the agent's body (a vertical capsule)
AGENT_TOP = 1.5  # m, boxes whose bottom is above this do not block the agent
# MJX reports a box contact only once the shapes overlap, and one physics substep
# moves the agent up to 5 cm, so the collision sphere carries a skin this thick
# around the body: the skin takes the overlap before the contact solver stops the
# agent, and the body itself stays clear (mindjax.sim.physics).
CONTACT_SKIN = 0.04  # m
CLEARANCE = AGENT_RADIUS + CONTACT_SKIN  # m, how far the agent's centre stays from obstacles


@dataclasses.dataclass(frozen=True)
class HouseConfig:
    min_rooms: int = 2
    max_rooms: int = 8
    room_types: tuple[str, ...] = ROOM_TYPES
    min_room_size: float = 2.6  # m, shortest side of a room
    max_extent: float = 16.0  # m, the house footprint fits in a square of this side
    wall_height: float = 2.7  # m
    wall_thickness: float = 0.1  # m
    door_width: float = 1.0  # m
    door_height: float = 2.1  # m
    objects_per_room: tuple[int, int] = (2, 5)  # floor or wall objects, before small objects on top
    on_top_prob: float = 0.6  # chance that a surface object gets a small object on it
    in_prior_prob: float = 0.85  # chance an object is drawn from the room type's prior (else any kind)
    cell_size: float = 0.1  # m, navigation grid resolution
    agent_radius: float = CLEARANCE  # m, obstacles are dilated by this in the navigation grid

    def __post_init__(self):
        if not isinstance(self.min_rooms, int) or self.min_rooms < 1:
            checks.bad(self, "min_rooms", "must be an integer >= 1")
        if not isinstance(self.max_rooms, int) or self.max_rooms < self.min_rooms:
            checks.bad(self, "max_rooms", f"must be an integer >= min_rooms={self.min_rooms}")
        if not self.room_types:
            checks.bad(self, "room_types", "must name at least one room type")
        unknown = [r for r in self.room_types if r not in ROOM_TYPES]
        if unknown:
            checks.bad(self, "room_types", f"unknown room type(s) {unknown}; known: {list(ROOM_TYPES)}")
        if len(set(self.room_types)) < self.max_rooms:
            checks.bad(self, "room_types", f"needs at least max_rooms={self.max_rooms} distinct types (rooms of a house have distinct types)")
        checks.number(self, "min_room_size", "max_extent", "wall_height", "wall_thickness", "door_width",
                      "door_height", "cell_size", "agent_radius")
        if self.wall_height < 2.4:
            checks.bad(self, "wall_height", "must be at least 2.4 m")
        if self.door_height >= self.wall_height:
            checks.bad(self, "door_height", f"must be below wall_height={self.wall_height}")
        if self.door_width + 2 * self.wall_thickness >= self.min_room_size:
            checks.bad(self, "door_width", "leaves no wall beside the door in the smallest room")
        if 2 * self.agent_radius >= self.door_width:
            checks.bad(self, "agent_radius", f"agent does not fit through a door of width {self.door_width}")
        if self.cell_size > 0.1:
            checks.bad(self, "cell_size", "must be <= 0.1 m")
        lo, hi = self.objects_per_room
        if not (0 <= lo <= hi):
            checks.bad(self, "objects_per_room", "must be (lo, hi) with 0 <= lo <= hi")
        for f in ("on_top_prob", "in_prior_prob"):
            if not 0.0 <= getattr(self, f) <= 1.0:
                checks.bad(self, f, "must lie in [0, 1]")
        side = self.min_room_size * self.max_rooms ** 0.5 * 1.5
        if self.max_extent < side:
            checks.bad(self, "max_extent", f"too small for {self.max_rooms} rooms of side >= {self.min_room_size} (need >= {side:.1f})")

    @property
    def grid_shape(self) -> tuple[int, int]:
        """Static shape of every house's navigation grid (covers max_extent)."""
        n = int(round(self.max_extent / self.cell_size))
        return n, n
