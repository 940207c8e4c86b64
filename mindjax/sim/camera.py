"""The agent's egocentric camera: a ray caster over the house's axis-aligned boxes.

The camera only turns about z (pose = x, y, yaw), so every pixel of an image
column shares one horizontal direction. Rendering runs in two phases:

1. per column, a 2-D slab test against every box footprint gives the
   horizontal interval in which the column's vertical plane crosses the box;
   the K boxes entered first are kept (walls run floor to ceiling, so only a
   few boxes ever stand in front of the first wall);
2. per pixel, the vertical slab of those K candidates, plus the floor and
   ceiling planes, decides the nearest hit.

This is exact whenever no column has more than K boxes entered before its
nearest hit (`CameraConfig.candidates`, 16 by default; houses hold 20-120
boxes). Stock MuJoCo (`mujoco.mj_multiRay` on `House.to_mjcf()`) is the
reference it is tested against.

Segmentation: index i of the box hit (geom "box_<i>"), or one of
SEG_FLOOR (-1), SEG_CEILING (-2), SEG_VOID (-3, the ray leaves the house).
Depth is the distance along each pixel's unit ray; 0 where the ray hits nothing.
"""

from __future__ import annotations

import dataclasses
import math

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from mindjax.scenes.arrays import SceneArrays
from mindjax.scenes.catalogue import (
    PATTERN_PLANKS, PATTERN_STRIPES, PATTERN_TILES, PATTERN_WAINSCOT, ROOM_STYLES, ROOM_TYPES,
)

SEG_FLOOR, SEG_CEILING, SEG_VOID = -1, -2, -3
VOID_RGB = (0.04, 0.04, 0.08)
CEILING_RGB = (0.93, 0.93, 0.9)
HALLWAY_FLOOR_RGB = (0.6, 0.6, 0.6)  # floor under walls / between rooms
_BIG = 1e9

# per room type: floor rgb, floor pattern, wall rgb, wall pattern (indexed like ROOM_TYPES)
_FLOOR_RGB = np.array([ROOM_STYLES[t].floor_rgb for t in ROOM_TYPES], np.float32)
_FLOOR_PAT = np.array([ROOM_STYLES[t].floor_pattern for t in ROOM_TYPES], np.int32)
_WALL_RGB = np.array([ROOM_STYLES[t].wall_rgb for t in ROOM_TYPES], np.float32)
_WALL_PAT = np.array([ROOM_STYLES[t].wall_pattern for t in ROOM_TYPES], np.int32)


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    width: int = 64
    height: int = 64
    fov: float = 60.0  # horizontal field of view, degrees
    eye_height: float = 1.2  # m above the floor
    candidates: int = 16  # boxes kept per image column (see module docstring)
    fog: float = 0.04  # brightness falls as 1 / (1 + fog * depth)

    def __post_init__(self):
        for f in ("width", "height", "candidates"):
            v = getattr(self, f)
            if not isinstance(v, int) or v <= 0:
                raise ValueError(f"CameraConfig.{f}: must be a positive integer (got {v!r})")
        if not (isinstance(self.fov, (int, float)) and 0.0 < self.fov < 180.0):
            raise ValueError(f"CameraConfig.fov: must lie in (0, 180) degrees (got {self.fov!r})")
        if not (isinstance(self.eye_height, (int, float)) and self.eye_height > 0):
            raise ValueError(f"CameraConfig.eye_height: must be positive (got {self.eye_height!r})")
        if not (isinstance(self.fog, (int, float)) and self.fog >= 0):
            raise ValueError(f"CameraConfig.fog: must be >= 0 (got {self.fog!r})")

    @property
    def shape(self) -> tuple[int, int]:
        return self.height, self.width


@flax.struct.dataclass
class Frame:
    rgb: jax.Array  # (H, W, 3) float32 in [0, 1]
    depth: jax.Array  # (H, W) float32, metres along the unit ray (0: no hit)
    segmentation: jax.Array  # (H, W) int32: box index, or SEG_FLOOR / SEG_CEILING / SEG_VOID


def _image_plane(config: CameraConfig):
    """u (W,) to the right and v (H,) upwards on the image plane at focal distance 1."""
    tx = math.tan(math.radians(config.fov) / 2)
    ty = tx * config.height / config.width
    u = (2 * (np.arange(config.width) + 0.5) / config.width - 1) * tx
    v = (1 - 2 * (np.arange(config.height) + 0.5) / config.height) * ty
    return jnp.asarray(u, jnp.float32), jnp.asarray(v, jnp.float32)


def _basis(yaw):
    fwd = jnp.stack([jnp.cos(yaw), jnp.sin(yaw)])
    right = jnp.stack([jnp.sin(yaw), -jnp.cos(yaw)])
    return fwd, right


def camera_rays(pose, config: CameraConfig = CameraConfig()):
    """(origin (3,), dirs (H, W, 3)): the camera centre and each pixel's unit ray in world frame."""
    pose = jnp.asarray(pose, jnp.float32)
    u, v = _image_plane(config)
    fwd, right = _basis(pose[2])
    h = fwd[None, :] + u[:, None] * right[None, :]  # (W, 2)
    d = jnp.concatenate(
        [jnp.broadcast_to(h[None], (v.shape[0],) + h.shape), jnp.broadcast_to(v[:, None, None], (v.shape[0], h.shape[0], 1))],
        axis=-1,
    )
    d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    origin = jnp.stack([pose[0], pose[1], jnp.float32(config.eye_height)])
    return origin, d


def _safe_inv(x):
    return jnp.where(jnp.abs(x) < 1e-12, jnp.copysign(_BIG, x), 1.0 / x)


def room_type_at(scene: SceneArrays, xy):
    """Room type index (into ROOM_TYPES) of the room holding the point(s) xy (..., 2); -1 outside all."""
    x, y = xy[..., 0:1], xy[..., 1:2]
    r = scene.room_rect
    inside = (x >= r[:, 0]) & (x < r[:, 2]) & (y >= r[:, 1]) & (y < r[:, 3]) & scene.room_mask
    first = jnp.argmax(inside, axis=-1)
    return jnp.where(jnp.any(inside, axis=-1), scene.room_type[first], -1)


def _pattern(pat, a, b, z):
    """Brightness factor of a procedural pattern at surface coordinates (a, b), height z."""
    tiles = jnp.where((jnp.floor(a / 0.5) + jnp.floor(b / 0.5)) % 2 == 0, 1.0, 0.82)
    grout = jnp.where((jnp.abs(a / 0.5 - jnp.round(a / 0.5)) < 0.04) | (jnp.abs(b / 0.5 - jnp.round(b / 0.5)) < 0.04), 0.6, 1.0)
    planks = jnp.where(jnp.floor(b / 0.2) % 2 == 0, 1.0, 0.85) * jnp.where(jnp.abs(b / 0.2 - jnp.round(b / 0.2)) < 0.05, 0.7, 1.0)
    stripes = jnp.where(jnp.floor(a / 0.25) % 2 == 0, 1.0, 0.8)
    wainscot = jnp.where(z < 0.9, 0.7, 1.0) * jnp.where(jnp.abs(z - 0.9) < 0.03, 0.5, 1.0)
    out = jnp.ones_like(a)
    out = jnp.where(pat == PATTERN_TILES, tiles * grout, out)
    out = jnp.where(pat == PATTERN_PLANKS, planks, out)
    out = jnp.where(pat == PATTERN_STRIPES, stripes, out)
    out = jnp.where(pat == PATTERN_WAINSCOT, wainscot, out)
    return out


def render(scene: SceneArrays, pose, config: CameraConfig = CameraConfig()) -> Frame:
    """Render one egocentric frame of `scene` from `pose` = (x, y, yaw). Pure; jit and vmap it."""
    pose = jnp.asarray(pose, jnp.float32)
    u, v = _image_plane(config)
    fwd, right = _basis(pose[2])
    ox, oy, ez = pose[0], pose[1], jnp.float32(config.eye_height)
    hw = fwd[None, :] + u[:, None] * right[None, :]  # (W, 2) horizontal ray, length sqrt(1 + u^2)
    hnorm = jnp.sqrt(1.0 + u * u)  # (W,)
    hdir = hw / hnorm[:, None]  # unit horizontal direction per column
    tan_phi = v[:, None] / hnorm[None, :]  # (H, W): rise per metre of horizontal travel
    sec = jnp.sqrt(1.0 + tan_phi * tan_phi)  # depth = horizontal distance * sec

    # -- phase 1: per column, 2-D slab test against all box footprints ---------------
    lo = scene.box_center - scene.box_half  # (B, 3)
    hi = scene.box_center + scene.box_half
    inv = _safe_inv(hdir)  # (W, 2)
    ta = (lo[None, :, :2] - jnp.stack([ox, oy])) * inv[:, None, :]  # (W, B, 2)
    tb = (hi[None, :, :2] - jnp.stack([ox, oy])) * inv[:, None, :]
    tmin, tmax = jnp.minimum(ta, tb), jnp.maximum(ta, tb)
    t0 = jnp.max(tmin, axis=-1)  # (W, B) horizontal entry
    t1 = jnp.min(tmax, axis=-1)  # horizontal exit
    axis2 = (tmin[..., 1] > tmin[..., 0]).astype(jnp.int32)  # entry face: 0 -> x face, 1 -> y face
    valid = scene.box_mask[None, :] & (t1 >= jnp.maximum(t0, 0.0))
    key = jnp.where(valid, jnp.maximum(t0, 0.0), jnp.inf)
    k = min(config.candidates, scene.box_center.shape[0])
    _, cand = jax.lax.top_k(-key, k)  # (W, K) box indices, nearest entry first

    def take(a):
        return jnp.take_along_axis(a, cand, axis=1)

    c_t0, c_t1, c_valid, c_axis = take(t0), take(t1), take(valid), take(axis2)
    c_zlo, c_zhi = lo[:, 2][cand], hi[:, 2][cand]  # (W, K)

    # -- phase 2: per pixel, vertical slab over the candidates -----------------------
    # a level ray (odd heights have one) gets a tiny slope: its slab bounds are then +-1e12 m,
    # which is exactly "inside the slab" or "never inside" for any box it could meet
    inv_tan = _safe_inv(jnp.where(jnp.abs(tan_phi) < 1e-12, 1e-12, tan_phi))[..., None]  # (H, W, 1)
    za = (c_zlo[None] - ez) * inv_tan  # (H, W, K)
    zb = (c_zhi[None] - ez) * inv_tan
    tz0 = jnp.minimum(za, zb)
    tz1 = jnp.maximum(za, zb)
    enter = jnp.maximum(c_t0[None], tz0)
    leave = jnp.minimum(c_t1[None], tz1)
    hit = c_valid[None] & (leave >= jnp.maximum(enter, 0.0))
    t_box = jnp.where(hit, jnp.maximum(enter, 0.0), jnp.inf)  # (H, W, K)
    best = jnp.argmin(t_box, axis=-1)  # (H, W)
    t_best = jnp.take_along_axis(t_box, best[..., None], axis=-1)[..., 0]
    box_id = jnp.take_along_axis(jnp.broadcast_to(cand[None], t_box.shape), best[..., None], axis=-1)[..., 0]
    vertical_face = jnp.take_along_axis(tz0 > c_t0[None], best[..., None], axis=-1)[..., 0]
    face_axis = jnp.take_along_axis(jnp.broadcast_to(c_axis[None], t_box.shape), best[..., None], axis=-1)[..., 0]

    # floor (z = 0) and ceiling (z = wall height) inside the house bounds
    t_floor = jnp.where(tan_phi < 0, -ez * inv_tan[..., 0], jnp.inf)
    # the ceiling plane only where the ray heads towards it (up from inside, down from above the house)
    t_ceil = jnp.where(tan_phi * (scene.wall_height - ez) > 0, (scene.wall_height - ez) * inv_tan[..., 0], jnp.inf)
    t_plane = jnp.minimum(t_floor, t_ceil)
    px = ox + t_plane * hdir[None, :, 0]
    py = oy + t_plane * hdir[None, :, 1]
    b = scene.bounds
    in_bounds = (px >= b[0]) & (px <= b[2]) & (py >= b[1]) & (py <= b[3])
    t_plane = jnp.where(in_bounds, t_plane, jnp.inf)
    plane_seg = jnp.where(t_floor <= t_ceil, SEG_FLOOR, SEG_CEILING)

    use_box = t_best <= t_plane
    t_h = jnp.where(use_box, t_best, t_plane)
    seg = jnp.where(use_box, box_id, plane_seg)
    seg = jnp.where(jnp.isfinite(t_h), seg, SEG_VOID).astype(jnp.int32)
    t_h = jnp.where(jnp.isfinite(t_h), t_h, 0.0)
    depth = t_h * sec

    # -- colour --------------------------------------------------------------------
    hx = ox + t_h * hdir[None, :, 0]
    hy = oy + t_h * hdir[None, :, 1]
    hz = ez + t_h * tan_phi
    sid = jnp.clip(seg, 0, None)
    is_wall = scene.box_is_wall[sid] & (seg >= 0)
    is_floor = seg == SEG_FLOOR
    # floors and walls look like the room they belong to: the room under a floor hit, and for a
    # wall the room just in front of the hit (on the camera's side); one lookup per pixel
    back = jnp.where(is_wall, jnp.minimum(t_h, 0.08), 0.0)
    room = room_type_at(scene, jnp.stack([hx - back * hdir[None, :, 0], hy - back * hdir[None, :, 1]], -1))
    r = jnp.clip(room, 0, None)
    along = jnp.where(face_axis == 0, hy, hx)  # horizontal coordinate along a wall face
    pat = jnp.where(is_floor, jnp.asarray(_FLOOR_PAT)[r], jnp.asarray(_WALL_PAT)[r])
    pat = jnp.where(room >= 0, pat, -1)
    look = jnp.where(is_floor[..., None], jnp.asarray(_FLOOR_RGB)[r], jnp.asarray(_WALL_RGB)[r])
    look = jnp.where((room >= 0)[..., None], look, jnp.where(is_floor[..., None], jnp.asarray(HALLWAY_FLOOR_RGB), 0.85))
    look = look * _pattern(pat, jnp.where(is_floor, hx, along), jnp.where(is_floor, hy, along), hz)[..., None]
    base = jnp.where((is_wall | is_floor)[..., None], look, scene.box_rgba[sid, :3])
    base = jnp.where((seg == SEG_CEILING)[..., None], jnp.asarray(CEILING_RGB), base)
    # shading by face: top faces brightest, y faces darker than x faces, undersides darkest
    shade = jnp.where(face_axis == 0, 0.85, 0.7)
    shade = jnp.where(vertical_face, jnp.where(tan_phi < 0, 1.0, 0.55), shade)
    shade = jnp.where(seg < 0, 1.0, shade)
    rgb = base * (shade / (1.0 + config.fog * depth))[..., None]
    rgb = jnp.where((seg == SEG_VOID)[..., None], jnp.asarray(VOID_RGB), rgb)
    return Frame(rgb=jnp.clip(rgb, 0.0, 1.0).astype(jnp.float32), depth=depth.astype(jnp.float32), segmentation=seg)
