"""What a house can hold: room types and their appearance, the colour palette,
and the object catalogue (each kind a compound of 1-4 axis-aligned boxes).

Object parts are given in the object's local frame: the origin is the centre
of the footprint on the supporting surface, +y is the object's back (the side
that goes against a wall), z is up. A part is (cx, cy, cz, hx, hy, hz, shade):
centre, half extents in metres, and a brightness factor applied to the
object's colour so the parts of one object stay distinguishable.
"""

from __future__ import annotations

import dataclasses

# ---------------------------------------------------------------------------
# Rooms
# ---------------------------------------------------------------------------

# Floor / wall patterns understood by the camera (mindjax.sim.camera).
PATTERN_PLAIN, PATTERN_TILES, PATTERN_PLANKS, PATTERN_STRIPES, PATTERN_WAINSCOT = range(5)


@dataclasses.dataclass(frozen=True)
class RoomStyle:
    floor_rgb: tuple[float, float, float]
    floor_pattern: int
    wall_rgb: tuple[float, float, float]
    wall_pattern: int


# Every room type has its own floor and wall look, so a frame tells the room.
ROOM_STYLES: dict[str, RoomStyle] = {
    "kitchen": RoomStyle((0.85, 0.85, 0.80), PATTERN_TILES, (0.95, 0.93, 0.75), PATTERN_PLAIN),
    "living_room": RoomStyle((0.55, 0.36, 0.20), PATTERN_PLANKS, (0.88, 0.80, 0.68), PATTERN_WAINSCOT),
    "dining_room": RoomStyle((0.45, 0.28, 0.16), PATTERN_PLANKS, (0.80, 0.55, 0.50), PATTERN_STRIPES),
    "bedroom": RoomStyle((0.70, 0.62, 0.80), PATTERN_PLAIN, (0.72, 0.78, 0.92), PATTERN_STRIPES),
    "bathroom": RoomStyle((0.75, 0.90, 0.95), PATTERN_TILES, (0.85, 0.95, 0.95), PATTERN_WAINSCOT),
    "office": RoomStyle((0.35, 0.38, 0.45), PATTERN_PLAIN, (0.82, 0.82, 0.85), PATTERN_PLAIN),
    "garage": RoomStyle((0.45, 0.45, 0.45), PATTERN_PLAIN, (0.60, 0.60, 0.58), PATTERN_STRIPES),
    "gym": RoomStyle((0.20, 0.35, 0.25), PATTERN_TILES, (0.92, 0.75, 0.55), PATTERN_PLAIN),
    "hallway": RoomStyle((0.65, 0.50, 0.35), PATTERN_PLANKS, (0.95, 0.95, 0.92), PATTERN_PLAIN),
    "laundry_room": RoomStyle((0.80, 0.80, 0.90), PATTERN_TILES, (0.70, 0.88, 0.78), PATTERN_WAINSCOT),
}
ROOM_TYPES: tuple[str, ...] = tuple(ROOM_STYLES)

# ---------------------------------------------------------------------------
# Colours
# ---------------------------------------------------------------------------

COLORS: dict[str, tuple[float, float, float]] = {
    "red": (0.85, 0.12, 0.10),
    "orange": (0.95, 0.50, 0.08),
    "yellow": (0.95, 0.88, 0.15),
    "green": (0.15, 0.65, 0.20),
    "blue": (0.12, 0.30, 0.85),
    "purple": (0.50, 0.20, 0.70),
    "pink": (0.95, 0.55, 0.75),
    "brown": (0.45, 0.28, 0.12),
    "black": (0.08, 0.08, 0.08),
    "white": (0.96, 0.96, 0.96),
    "grey": (0.55, 0.55, 0.55),
    "teal": (0.10, 0.60, 0.60),
}
COLOR_NAMES: tuple[str, ...] = tuple(COLORS)

# ---------------------------------------------------------------------------
# Objects
# ---------------------------------------------------------------------------

FLOOR, ON, WALL = "floor", "on", "wall"

Part = tuple[float, float, float, float, float, float, float]


@dataclasses.dataclass(frozen=True)
class ObjectKind:
    name: str
    parts: tuple[Part, ...]
    placement: str  # FLOOR (stands on the floor), ON (on a surface), WALL (hung on a wall)
    rooms: tuple[str, ...]  # where it is usually found (the room-type prior)
    surface: bool = False  # small objects can be put on its top
    mount_z: float = 0.0  # WALL objects: height of the part frame's origin above the floor

    @property
    def half_footprint(self) -> tuple[float, float]:
        hx = max(abs(p[0]) + p[3] for p in self.parts)
        hy = max(abs(p[1]) + p[4] for p in self.parts)
        return hx, hy

    @property
    def height(self) -> float:
        return max(p[2] + p[5] for p in self.parts)


def _legs(hx, hy, top_z, leg=0.03, shade=0.7):
    """Two panel legs under a top, at the object's left and right ends."""
    h = top_z / 2
    return ((-hx + leg, 0.0, h, leg, hy * 0.9, h, shade), (hx - leg, 0.0, h, leg, hy * 0.9, h, shade))


def _kind(name, parts, placement=FLOOR, rooms=(), surface=False, mount_z=0.0):
    return ObjectKind(name, tuple(parts), placement, tuple(rooms), surface, mount_z)


OBJECT_KINDS: tuple[ObjectKind, ...] = (
    # kitchen
    _kind("refrigerator", [(0, 0, 0.9, 0.38, 0.35, 0.9, 1.0), (-0.25, -0.36, 1.1, 0.03, 0.01, 0.35, 0.6)], rooms=["kitchen"]),
    _kind("oven", [(0, 0, 0.43, 0.35, 0.32, 0.43, 1.0), (0, 0, 0.88, 0.35, 0.32, 0.02, 0.4), (0, -0.33, 0.4, 0.25, 0.01, 0.2, 0.5)], rooms=["kitchen"]),
    _kind("kitchen_counter", [(0, 0.02, 0.43, 0.6, 0.28, 0.43, 0.9), (0, 0, 0.89, 0.62, 0.31, 0.03, 1.0)], rooms=["kitchen"], surface=True),
    _kind("dishwasher", [(0, 0, 0.43, 0.3, 0.3, 0.43, 1.0), (0, -0.31, 0.8, 0.28, 0.01, 0.05, 0.5)], rooms=["kitchen"]),
    _kind("kitchen_sink", [(0, 0.02, 0.43, 0.45, 0.28, 0.43, 0.85), (0, 0, 0.9, 0.47, 0.31, 0.04, 1.0), (0, 0.25, 1.05, 0.03, 0.03, 0.12, 0.5)], rooms=["kitchen"]),
    _kind("microwave", [(0, 0, 0.15, 0.25, 0.18, 0.15, 1.0), (-0.05, -0.185, 0.15, 0.15, 0.005, 0.1, 0.35)], ON, rooms=["kitchen"]),
    _kind("kettle", [(0, 0, 0.12, 0.09, 0.09, 0.12, 1.0), (0, 0, 0.26, 0.05, 0.05, 0.02, 0.6)], ON, rooms=["kitchen"]),
    _kind("toaster", [(0, 0, 0.1, 0.14, 0.09, 0.1, 1.0)], ON, rooms=["kitchen"]),
    _kind("water_dispenser", [(0, 0, 0.5, 0.17, 0.17, 0.5, 1.0), (0, 0, 1.15, 0.13, 0.13, 0.15, 0.6)], rooms=["kitchen", "office"]),
    # dining
    _kind("dining_table", [(0, 0, 0.74, 0.8, 0.45, 0.03, 1.0), *_legs(0.8, 0.45, 0.71)], rooms=["dining_room", "kitchen"], surface=True),
    _kind("chair", [(0, 0, 0.45, 0.22, 0.22, 0.03, 1.0), (0, 0.2, 0.75, 0.22, 0.02, 0.28, 0.85), *_legs(0.22, 0.22, 0.42)], rooms=["dining_room", "kitchen", "office"]),
    _kind("sideboard", [(0, 0, 0.42, 0.75, 0.25, 0.42, 1.0), (0, -0.255, 0.42, 0.7, 0.005, 0.02, 0.6)], rooms=["dining_room", "living_room"], surface=True),
    _kind("china_cabinet", [(0, 0, 0.95, 0.5, 0.22, 0.95, 1.0), (0, -0.225, 1.35, 0.45, 0.005, 0.45, 0.5)], rooms=["dining_room"]),
    # living room
    _kind("sofa", [(0, 0.05, 0.22, 0.95, 0.4, 0.22, 1.0), (0, 0.38, 0.55, 0.95, 0.08, 0.2, 0.85), (-0.88, 0.0, 0.5, 0.08, 0.4, 0.12, 0.75), (0.88, 0.0, 0.5, 0.08, 0.4, 0.12, 0.75)], rooms=["living_room"]),
    _kind("armchair", [(0, 0.03, 0.22, 0.42, 0.4, 0.22, 1.0), (0, 0.36, 0.6, 0.42, 0.07, 0.22, 0.85), (-0.36, -0.02, 0.52, 0.06, 0.36, 0.1, 0.75), (0.36, -0.02, 0.52, 0.06, 0.36, 0.1, 0.75)], rooms=["living_room", "bedroom", "office"]),
    _kind("coffee_table", [(0, 0, 0.42, 0.55, 0.32, 0.03, 1.0), (0, 0, 0.2, 0.45, 0.25, 0.2, 0.7)], rooms=["living_room"], surface=True),
    _kind("tv_stand", [(0, 0, 0.25, 0.7, 0.22, 0.25, 1.0)], rooms=["living_room", "bedroom"], surface=True),
    _kind("television", [(0, 0.02, 0.4, 0.5, 0.03, 0.3, 1.0), (0, -0.033, 0.42, 0.46, 0.003, 0.26, 0.2), (0, 0.0, 0.05, 0.15, 0.1, 0.05, 0.6)], ON, rooms=["living_room", "bedroom"]),
    _kind("bookshelf", [(0, 0.17, 0.95, 0.45, 0.03, 0.95, 0.8), (-0.42, 0, 0.95, 0.03, 0.2, 0.95, 1.0), (0.42, 0, 0.95, 0.03, 0.2, 0.95, 1.0), (0, 0, 0.95, 0.42, 0.18, 0.02, 0.9)], rooms=["living_room", "office", "bedroom"]),
    _kind("fireplace", [(0, 0.05, 0.6, 0.75, 0.25, 0.6, 1.0), (0, -0.205, 0.35, 0.4, 0.005, 0.3, 0.15), (0, 0, 1.22, 0.85, 0.32, 0.04, 0.8)], rooms=["living_room"]),
    _kind("piano", [(0, 0.05, 0.6, 0.75, 0.25, 0.6, 1.0), (0, -0.3, 0.72, 0.72, 0.12, 0.03, 0.5)], rooms=["living_room"]),
    _kind("floor_lamp", [(0, 0, 0.02, 0.18, 0.18, 0.02, 0.6), (0, 0, 0.8, 0.02, 0.02, 0.78, 0.6), (0, 0, 1.62, 0.2, 0.2, 0.15, 1.0)], rooms=["living_room", "bedroom", "office"]),
    _kind("plant", [(0, 0, 0.2, 0.2, 0.2, 0.2, 0.6), (0, 0, 0.75, 0.3, 0.3, 0.35, 1.0)], rooms=["living_room", "office", "hallway", "dining_room"]),
    _kind("fish_tank", [(0, 0, 0.35, 0.5, 0.22, 0.35, 0.6), (0, 0, 0.95, 0.5, 0.22, 0.25, 1.0)], rooms=["living_room", "office"]),
    _kind("vase", [(0, 0, 0.15, 0.08, 0.08, 0.15, 1.0), (0, 0, 0.34, 0.05, 0.05, 0.04, 0.8)], ON, rooms=["living_room", "dining_room", "hallway"]),
    _kind("table_lamp", [(0, 0, 0.12, 0.04, 0.04, 0.12, 0.6), (0, 0, 0.33, 0.14, 0.14, 0.1, 1.0)], ON, rooms=["bedroom", "living_room", "office"]),
    # bedroom
    _kind("bed", [(0, 0, 0.25, 0.8, 1.0, 0.25, 1.0), (0, 0.97, 0.6, 0.82, 0.05, 0.6, 0.75), (0, 0.75, 0.56, 0.6, 0.15, 0.06, 1.2)], rooms=["bedroom"]),
    _kind("nightstand", [(0, 0, 0.27, 0.22, 0.2, 0.27, 1.0), (0, 0, 0.56, 0.24, 0.22, 0.02, 0.8)], rooms=["bedroom"], surface=True),
    _kind("dresser", [(0, 0, 0.45, 0.6, 0.25, 0.45, 1.0), (0, -0.255, 0.45, 0.55, 0.005, 0.02, 0.5), (0, 0, 0.92, 0.62, 0.27, 0.02, 0.8)], rooms=["bedroom"], surface=True),
    _kind("wardrobe", [(0, 0, 1.0, 0.55, 0.3, 1.0, 1.0), (0, -0.305, 1.0, 0.01, 0.005, 0.9, 0.4)], rooms=["bedroom"]),
    _kind("crib", [(0, 0, 0.3, 0.6, 0.35, 0.05, 1.0), (0, 0.33, 0.425, 0.6, 0.02, 0.425, 0.8), (0, -0.33, 0.425, 0.6, 0.02, 0.425, 0.8)], rooms=["bedroom"]),
    _kind("mirror", [(0, 0, 0.0, 0.3, 0.02, 0.45, 1.0), (0, -0.021, 0.0, 0.26, 0.001, 0.41, 1.3)], WALL, rooms=["bathroom", "bedroom", "hallway"], mount_z=1.55),
    # office
    _kind("desk", [(0, 0, 0.74, 0.7, 0.35, 0.03, 1.0), *_legs(0.7, 0.35, 0.71)], rooms=["office", "bedroom"], surface=True),
    _kind("office_chair", [(0, 0, 0.48, 0.25, 0.25, 0.04, 1.0), (0, 0.22, 0.85, 0.23, 0.03, 0.33, 0.85), (0, 0, 0.22, 0.04, 0.04, 0.22, 0.5)], rooms=["office"]),
    _kind("computer", [(0, 0.02, 0.28, 0.27, 0.02, 0.17, 1.0), (0, 0.02, 0.06, 0.03, 0.03, 0.06, 0.6), (0, 0.0, 0.01, 0.1, 0.08, 0.01, 0.6)], ON, rooms=["office"]),
    _kind("laptop", [(0, -0.05, 0.01, 0.17, 0.12, 0.01, 1.0), (0, 0.07, 0.13, 0.17, 0.005, 0.12, 0.7)], ON, rooms=["office", "bedroom", "living_room"]),
    _kind("printer", [(0, 0, 0.11, 0.22, 0.2, 0.11, 1.0), (0, -0.15, 0.2, 0.15, 0.05, 0.01, 0.6)], ON, rooms=["office"]),
    _kind("filing_cabinet", [(0, 0, 0.55, 0.23, 0.3, 0.55, 1.0), (0, -0.305, 0.8, 0.1, 0.005, 0.02, 0.4)], rooms=["office"]),
    _kind("whiteboard", [(0, 0, 0.0, 0.6, 0.02, 0.4, 1.0), (0, -0.021, -0.42, 0.62, 0.02, 0.02, 0.6)], WALL, rooms=["office"], mount_z=1.5),
    # bathroom
    _kind("toilet", [(0, -0.05, 0.2, 0.2, 0.28, 0.2, 1.0), (0, 0.25, 0.55, 0.22, 0.1, 0.2, 0.9)], rooms=["bathroom"]),
    _kind("bathtub", [(0, 0, 0.28, 0.85, 0.38, 0.28, 1.0), (0, 0, 0.57, 0.75, 0.28, 0.01, 0.7)], rooms=["bathroom"]),
    _kind("shower", [(0, 0, 0.05, 0.45, 0.45, 0.05, 1.0), (0, -0.44, 1.05, 0.45, 0.01, 0.95, 0.8), (-0.44, 0, 1.05, 0.01, 0.45, 0.95, 0.8)], rooms=["bathroom"]),
    _kind("bathroom_sink", [(0, 0.02, 0.4, 0.35, 0.22, 0.4, 0.85), (0, 0, 0.83, 0.37, 0.25, 0.03, 1.0)], rooms=["bathroom"]),
    _kind("towel_rack", [(0, 0, 0.0, 0.35, 0.04, 0.02, 0.6), (0, -0.02, -0.2, 0.3, 0.02, 0.2, 1.0)], WALL, rooms=["bathroom"], mount_z=1.4),
    # laundry
    _kind("washing_machine", [(0, 0, 0.43, 0.3, 0.3, 0.43, 1.0), (0, -0.305, 0.45, 0.18, 0.005, 0.18, 0.35)], rooms=["laundry_room", "bathroom"]),
    _kind("dryer", [(0, 0, 0.43, 0.3, 0.3, 0.43, 1.0), (0, 0, 0.82, 0.28, 0.28, 0.04, 0.6)], rooms=["laundry_room"]),
    _kind("ironing_board", [(0, 0, 0.85, 0.65, 0.18, 0.02, 1.0), (-0.35, 0, 0.42, 0.02, 0.15, 0.42, 0.5), (0.35, 0, 0.42, 0.02, 0.15, 0.42, 0.5)], rooms=["laundry_room"]),
    _kind("laundry_basket", [(0, 0, 0.25, 0.25, 0.2, 0.25, 1.0)], rooms=["laundry_room", "bathroom", "bedroom"]),
    _kind("shelving_unit", [(0, 0, 0.9, 0.5, 0.2, 0.9, 0.85), (0, -0.05, 0.6, 0.48, 0.16, 0.02, 1.0), (0, -0.05, 1.2, 0.48, 0.16, 0.02, 1.0)], rooms=["laundry_room", "garage"], surface=True),
    # garage
    _kind("car", [(0, 0, 0.45, 0.9, 2.0, 0.3, 1.0), (0, 0.1, 0.98, 0.8, 1.0, 0.23, 0.75), (0, 0, 0.15, 0.85, 1.8, 0.15, 0.3)], rooms=["garage"]),
    _kind("workbench", [(0, 0, 0.9, 0.8, 0.3, 0.04, 1.0), (0, 0, 0.3, 0.78, 0.28, 0.02, 0.8), *_legs(0.8, 0.3, 0.86)], rooms=["garage"], surface=True),
    _kind("tool_cabinet", [(0, 0, 0.5, 0.35, 0.25, 0.5, 1.0), (0, -0.255, 0.5, 0.3, 0.005, 0.4, 0.5)], rooms=["garage"]),
    _kind("bicycle", [(0, 0, 0.35, 0.05, 0.35, 0.35, 0.3), (0, 0, 0.72, 0.03, 0.45, 0.05, 1.0), (0, -0.35, 0.9, 0.2, 0.03, 0.03, 0.6)], rooms=["garage", "hallway"]),
    _kind("lawn_mower", [(0, 0, 0.175, 0.28, 0.35, 0.175, 1.0), (0, 0.45, 0.55, 0.25, 0.03, 0.3, 0.4)], rooms=["garage"]),
    # gym
    _kind("treadmill", [(0, 0, 0.12, 0.4, 0.9, 0.12, 0.5), (0, -0.8, 0.7, 0.38, 0.05, 0.45, 1.0), (0, -0.7, 1.2, 0.35, 0.15, 0.05, 0.8)], rooms=["gym"]),
    _kind("exercise_bike", [(0, 0, 0.1, 0.25, 0.5, 0.1, 0.5), (0, 0.25, 0.55, 0.12, 0.12, 0.35, 1.0), (0, -0.35, 0.75, 0.25, 0.08, 0.4, 0.8)], rooms=["gym"]),
    _kind("weight_bench", [(0, 0, 0.45, 0.18, 0.6, 0.05, 1.0), (0, 0, 0.2, 0.12, 0.5, 0.2, 0.5)], rooms=["gym"]),
    _kind("dumbbell_rack", [(0, 0, 0.4, 0.6, 0.2, 0.4, 0.6), (0, 0, 0.84, 0.55, 0.15, 0.04, 1.0)], rooms=["gym"]),
    _kind("punching_bag", [(0, 0, 0.04, 0.3, 0.3, 0.04, 0.5), (0, 0, 0.95, 0.2, 0.2, 0.55, 1.0)], rooms=["gym", "garage"]),
    # anywhere
    _kind("painting", [(0, 0, 0.0, 0.45, 0.02, 0.32, 1.0), (0, -0.021, 0.0, 0.4, 0.001, 0.27, 1.3)], WALL, rooms=["living_room", "dining_room", "bedroom", "hallway", "office"], mount_z=1.65),
    _kind("clock", [(0, 0, 0.0, 0.18, 0.02, 0.18, 1.0), (0, -0.021, 0.0, 0.14, 0.001, 0.14, 1.5)], WALL, rooms=["kitchen", "living_room", "office", "hallway"], mount_z=1.9),
    _kind("coat_rack", [(0, 0, 0.02, 0.2, 0.2, 0.02, 0.6), (0, 0, 0.9, 0.03, 0.03, 0.88, 1.0), (0, 0, 1.7, 0.2, 0.2, 0.05, 0.8)], rooms=["hallway"]),
    _kind("shoe_rack", [(0, 0, 0.25, 0.45, 0.16, 0.25, 1.0)], rooms=["hallway", "bedroom"], surface=True),
    _kind("trash_can", [(0, 0, 0.3, 0.17, 0.17, 0.3, 1.0), (0, 0, 0.62, 0.18, 0.18, 0.02, 0.6)], rooms=["kitchen", "office", "bathroom", "garage"]),
    _kind("radiator", [(0, 0.05, 0.45, 0.5, 0.06, 0.3, 1.0), (0, 0.05, 0.08, 0.45, 0.04, 0.08, 0.6)], rooms=["living_room", "bedroom", "bathroom", "hallway", "office"]),
    _kind("fan", [(0, 0, 0.02, 0.18, 0.18, 0.02, 0.6), (0, 0, 0.55, 0.03, 0.03, 0.53, 0.6), (0, 0, 1.2, 0.22, 0.08, 0.22, 1.0)], rooms=["bedroom", "office", "gym", "living_room"]),
)
OBJECT_NAMES: tuple[str, ...] = tuple(k.name for k in OBJECT_KINDS)
KIND_INDEX: dict[str, int] = {n: i for i, n in enumerate(OBJECT_NAMES)}

assert len(set(OBJECT_NAMES)) == len(OBJECT_NAMES)
assert all(1 <= len(k.parts) <= 4 for k in OBJECT_KINDS)
assert all(r in ROOM_STYLES for k in OBJECT_KINDS for r in k.rooms)
