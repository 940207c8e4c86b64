"""SceneArrays: one house as a padded, fixed-shape pytree that jit/vmap can carry.

Box i of the arrays is geom "box_<i>" of `House.to_mjcf()`. Padding boxes have
`box_mask == False` and are parked far below the floor (PARK_Z), where neither
the camera nor the physics meets them.
"""

from __future__ import annotations

import flax.struct
import jax

PARK_Z = -1000.0  # z of the centre of an unused (padding) box
DEFAULT_MAX_BOXES = 128  # box budget of the simulator template; generated houses hold 20-120 boxes


@flax.struct.dataclass
class SceneArrays:
    box_center: jax.Array  # (B, 3) float32
    box_half: jax.Array  # (B, 3) float32, half extents
    box_rgba: jax.Array  # (B, 4) float32
    box_is_wall: jax.Array  # (B,) bool: takes its look from the room it faces
    box_object: jax.Array  # (B,) int32: object index, -1 for walls and padding
    box_mask: jax.Array  # (B,) bool: a real box
    room_rect: jax.Array  # (R, 4) float32: x0, y0, x1, y1 between wall centre lines
    room_type: jax.Array  # (R,) int32: index into catalogue.ROOM_TYPES, -1 padding
    room_mask: jax.Array  # (R,) bool
    bounds: jax.Array  # (4,) float32: x0, y0, x1, y1 of the floor (outer wall faces)
    wall_height: jax.Array  # () float32
    free: jax.Array  # (G, G) bool navigation grid, [i, j] = cell at x index i, y index j
    grid_origin: jax.Array  # (2,) float32: world (x, y) of the corner of cell [0, 0]
    cell_size: jax.Array  # () float32
    n_boxes: jax.Array  # () int32

    @property
    def max_boxes(self) -> int:
        return self.box_center.shape[-2]
