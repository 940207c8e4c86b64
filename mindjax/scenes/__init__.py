"""Procedural houses: floor plans, furniture, MJCF export, padded arrays, navigation grid."""

from mindjax.scenes.arrays import DEFAULT_MAX_BOXES, PARK_Z, SceneArrays
from mindjax.scenes.catalogue import COLOR_NAMES, COLORS, OBJECT_KINDS, OBJECT_NAMES, ROOM_STYLES, ROOM_TYPES
from mindjax.scenes.config import AGENT_RADIUS, AGENT_TOP, HouseConfig
from mindjax.scenes.generator import generate_house
from mindjax.scenes.house import RELATIONS, Door, House, HouseObject, Room
from mindjax.scenes.navigation import DistanceField, distance_field, geodesic_distance

__all__ = [
    "AGENT_RADIUS", "AGENT_TOP", "DEFAULT_MAX_BOXES", "COLORS", "COLOR_NAMES", "OBJECT_KINDS", "OBJECT_NAMES", "PARK_Z", "RELATIONS",
    "ROOM_STYLES", "ROOM_TYPES", "Door", "DistanceField", "House", "HouseConfig", "HouseObject", "Room",
    "SceneArrays", "distance_field", "generate_house", "geodesic_distance",
]
