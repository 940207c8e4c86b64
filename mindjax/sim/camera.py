"""The agent's egocentric camera: a ray caster over the house's axis-aligned boxes.

The camera only turns about z (pose = x, y, yaw), so all pixels of an image column share one
horizontal direction: a column's rays lie in one vertical plane. Rendering runs in three phases.

1. Per column, a 2-D slab test against every box footprint gives the horizontal distance at which the
   column's plane enters each box. The nearest floor-to-ceiling box it enters (a wall) is the column's
   *blocker*: a ray from a camera inside the house either hits the blocker or meets the floor or the
   ceiling before it. The boxes entered no further than the blocker (the blocker included; under 2 per
   column on average, 11 at most in 2,000 random views) are the column's *near set*, kept as a bit set.
2. Per pixel, a vertical slab test against K boxes of its column's near set at a time (K =
   `CameraConfig.candidates`), plus the floor and ceiling planes, picks the nearest hit. Each hit is
   packed into one int32, its distance's bits above the box's slot, so that "nearest" is one integer
   minimum (boxes entered within 2^-19 of the same distance may come out in either order); the winner's
   distance is then recomputed exactly. Rounds repeat while a column has boxes left, and a column where
   some ray does get past its blocker (a camera outside or above the house) takes in all the boxes
   beyond it. So the hit is the nearest over all boxes for any pose, as if every box were tested, while
   a typical frame needs one round. Under vmap a batch runs as many rounds as its most demanding frame.
3. Colour: the room under a floor hit (or in front of a wall hit) gives look and pattern; face shading
   and fog make one factor per pixel, which scales one entry of a per-frame colour table.

Stock MuJoCo (`mujoco.mj_multiRay` on `House.to_mjcf()`) is the reference it is tested against.
Everything has static shapes, so jit and vmap it over houses and poses. The code is shaped for
XLA:CPU: per-pixel work is unrolled over candidates and rooms into single vectorised loops, and
`_keep` marks where intermediate results must be stored rather than recomputed.

Segmentation: index i of the box hit (geom "box_<i>"), or one of
SEG_FLOOR (-1), SEG_CEILING (-2), SEG_VOID (-3, the ray leaves the house).
Depth is the distance along each pixel's unit ray; 0 where the ray hits nothing.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from mindjax import checks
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
    candidates: int = 12  # boxes each round tests per image column (see module docstring)
    fog: float = 0.04  # brightness falls as 1 / (1 + fog * depth)

    def __post_init__(self):
        checks.positive_int(self, "width", "height", "candidates")
        checks.number(self, "fov", "eye_height")
        if not self.fov < 180.0:
            checks.bad(self, "fov", "must lie in (0, 180) degrees")
        checks.number(self, "fog", allow_zero=True)

    @property
    def shape(self) -> tuple[int, int]:
        return self.height, self.width


@flax.struct.dataclass
class Frame:
    rgb: jax.Array  # (H, W, 3) float32 in [0, 1]
    depth: jax.Array  # (H, W) float32, metres along the unit ray (0: no hit)
    segmentation: jax.Array  # (H, W) int32: box index, or SEG_FLOOR / SEG_CEILING / SEG_VOID


def _image_plane_np(config: CameraConfig):
    """u (W,) to the right and v (H,) upwards on the image plane at focal distance 1, as NumPy float32."""
    tx = math.tan(math.radians(config.fov) / 2)
    ty = tx * config.height / config.width
    u = (2 * (np.arange(config.width) + 0.5) / config.width - 1) * tx
    v = (1 - 2 * (np.arange(config.height) + 0.5) / config.height) * ty
    return u.astype(np.float32), v.astype(np.float32)


def _image_plane(config: CameraConfig):
    """u (W,) to the right and v (H,) upwards on the image plane at focal distance 1."""
    u, v = _image_plane_np(config)
    return jnp.asarray(u), jnp.asarray(v)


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


def _even(n):
    """n % 2 == 0 for integer-valued floats, without a floating-point remainder (a scalar libm call)."""
    return jnp.floor(n * 0.5) * 2.0 == n


def _pattern(pat, a, b, z):
    """Brightness factor of a procedural pattern at surface coordinates (a, b), height z."""
    tiles = jnp.where(_even(jnp.floor(a / 0.5) + jnp.floor(b / 0.5)), 1.0, 0.82)
    grout = jnp.where((jnp.abs(a / 0.5 - jnp.round(a / 0.5)) < 0.04) | (jnp.abs(b / 0.5 - jnp.round(b / 0.5)) < 0.04), 0.6, 1.0)
    planks = jnp.where(_even(jnp.floor(b / 0.2)), 1.0, 0.85) * jnp.where(jnp.abs(b / 0.2 - jnp.round(b / 0.2)) < 0.05, 0.7, 1.0)
    stripes = jnp.where(_even(jnp.floor(a / 0.25)), 1.0, 0.8)
    wainscot = jnp.where(z < 0.9, 0.7, 1.0) * jnp.where(jnp.abs(z - 0.9) < 0.03, 0.5, 1.0)
    out = jnp.ones_like(a)
    out = jnp.where(pat == PATTERN_TILES, tiles * grout, out)
    out = jnp.where(pat == PATTERN_PLANKS, planks, out)
    out = jnp.where(pat == PATTERN_STRIPES, stripes, out)
    out = jnp.where(pat == PATTERN_WAINSCOT, wainscot, out)
    return out


_CHUNK = 16  # boxes per step of the per-column loops: one 16-bit word of a column's box sets
_NO_HIT = np.int32(0x7FFFFFFF)  # a packed "no hit": above the bits of every finite distance
_FINITE = np.int32(0x7F800000)  # packed hits below this are at a finite distance


def _keep(go, *arrays):
    """`arrays` unchanged, but stored in memory at this point of the computation.

    XLA:CPU fuses a cheap producer into each of its consumers and recomputes it there: a per-column
    table once per pixel, a per-pixel value once per colour channel, and a gather's index without
    vectorising. Passing arrays through a while loop that does not run (`go`: a False that XLA cannot
    see at compile time) makes it store them instead. Only speed depends on this; other backends
    fuse differently (and would pay a device-to-host sync per loop), so there it does nothing.
    """
    if jax.default_backend() != "cpu":
        return arrays if len(arrays) > 1 else arrays[0]

    def flip(x):
        return ~x if x.dtype == jnp.bool_ else (-x if jnp.issubdtype(x.dtype, jnp.floating) else x ^ 1)

    def body(state):
        run, xs = state
        return jnp.zeros_like(run), tuple(jnp.where(run, x, flip(x)) for x in xs)  # xs again: run is True here

    out = jax.lax.while_loop(lambda s: s[0], body, (go, arrays))[1]
    return out if len(out) > 1 else out[0]


def _footprint(x0, y0, x1, y1, ox, oy, ix, iy):
    """2-D slab test of box footprints against columns from (ox, oy) with inverse directions (ix, iy):
    (x entry, y entry, entry, exit) horizontal distances."""
    ax, bx = (x0 - ox) * ix, (x1 - ox) * ix
    ay, by = (y0 - oy) * iy, (y1 - oy) * iy
    tx, ty = jnp.minimum(ax, bx), jnp.minimum(ay, by)
    return tx, ty, jnp.maximum(tx, ty), jnp.minimum(jnp.maximum(ax, bx), jnp.maximum(ay, by))


def _entry(t0, t1, real):
    """Where a column enters a box's footprint, clamped at 0 (camera inside it); inf where it misses."""
    return jnp.where(real & (t1 >= jnp.maximum(t0, 0.0)), jnp.maximum(t0, 0.0), jnp.inf)


def _pop_bits(words, k, none):
    """The k lowest set bits of the columns' box sets `words` (NW, W) of _CHUNK bits: box indices
    (k, W), `none` once a set is empty; and the sets left."""
    nw = words.shape[0]

    def pop(i, state):
        words, out = state
        first = jnp.full(words.shape[1:], nw, jnp.int32)  # first non-empty word, and its bits
        w = jnp.zeros(words.shape[1:], words.dtype)
        for j in reversed(range(nw)):
            first = jnp.where(words[j] != 0, j, first)
            w = jnp.where(words[j] != 0, words[j], w)
        out = out.at[i].set(jnp.where(first < nw, first * _CHUNK + 31 - jax.lax.clz(w & -w), none))
        words = jnp.where(jnp.arange(nw)[:, None] == first, words & (words - 1), words)
        return words, out

    words, out = jax.lax.fori_loop(0, k, pop, (words, jnp.zeros((k,) + words.shape[1:], jnp.int32)))
    return out, words


@functools.partial(jax.jit, static_argnames="config")
def render(scene: SceneArrays, pose, config: CameraConfig = CameraConfig()) -> Frame:
    """Render one egocentric frame of `scene` from `pose` = (x, y, yaw). Pure; vmap it.

    Jitted here (the camera config static): called on its own it runs as one program, not as a few
    hundred operations dispatched one by one; inside a caller's jit or vmap it is inlined, and its
    trace is made once per process for a given scene layout and camera, whichever program calls it."""
    pose = jnp.asarray(pose, jnp.float32)
    n_box = scene.box_center.shape[0]
    u, v = _image_plane(config)
    n_up = int(np.sum(_image_plane_np(config)[1] >= 0))  # rows 0 .. n_up-1 look up (or level), the rest down
    fwd, right = _basis(pose[2])
    ox, oy, ez = pose[0], pose[1], jnp.float32(config.eye_height)
    go = jnp.isnan(pose[0])  # False, for _keep
    hw = fwd[None, :] + u[:, None] * right[None, :]  # (W, 2) horizontal ray, length sqrt(1 + u^2)
    hnorm = jnp.sqrt(1.0 + u * u)  # (W,)
    hdir = hw / hnorm[:, None]  # unit horizontal direction per column
    hdx, hdy = hdir[:, 0], hdir[:, 1]
    tan_phi = v[:, None] / hnorm[None, :]  # (H, W): rise per metre of horizontal travel
    sec = jnp.sqrt(1.0 + tan_phi * tan_phi)  # depth = horizontal distance * sec
    # a level ray (odd heights have one) gets a tiny slope: its slab bounds are then +-1e12 m,
    # which is exactly "inside the slab" or "never inside" for any box it could meet
    inv_tan = _safe_inv(jnp.where(jnp.abs(tan_phi) < 1e-12, 1e-12, tan_phi))  # (H, W)
    inv = _safe_inv(hdir)  # (W, 2)
    ix, iy = inv[:, 0], inv[:, 1]
    lo = scene.box_center - scene.box_half  # (B, 3)
    hi = scene.box_center + scene.box_half
    dlo, dhi = lo[:, 2] - ez, hi[:, 2] - ez  # box bottoms and tops above the eye

    # -- phase 1: per column, the blocker and the boxes entered before it ---------------
    blocker = scene.box_mask & (lo[:, 2] <= 0.0) & (hi[:, 2] >= scene.wall_height)  # floor to ceiling
    rows = jnp.stack([lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1], scene.box_mask, blocker], axis=-1).astype(jnp.float32)
    pad = -n_box % _CHUNK
    rows = jnp.concatenate([rows, jnp.zeros((pad, 6), jnp.float32)]).reshape(-1, _CHUNK, 6)  # padding: no box
    n_chunk = rows.shape[0]

    def key(row):
        """(W,): where each column enters the box of `row` (inf: it misses)."""
        _, _, t0, t1 = _footprint(row[0], row[1], row[2], row[3], ox, oy, ix, iy)
        return _entry(t0, t1, row[4] > 0)

    def nearest_blocker(c, t):
        chunk = jax.lax.dynamic_index_in_dim(rows, c, keepdims=False)
        for r in range(_CHUNK):
            t = jnp.minimum(t, jnp.where(chunk[r, 5] > 0, key(chunk[r]), jnp.inf))
        return t

    t_block = jax.lax.fori_loop(0, n_chunk, nearest_blocker, jnp.full(hdx.shape, jnp.inf))  # (W,)

    def box_sets(c, words):
        """Chunk c's word of the columns' box sets: boxes entered up to the blocker in the low 16 bits
        (the near set), beyond it in the high 16 (the far set)."""
        chunk = jax.lax.dynamic_index_in_dim(rows, c, keepdims=False)
        w = jnp.zeros(hdx.shape, jnp.uint32)
        for r in range(_CHUNK):
            kr = key(chunk[r])
            w = w | jnp.where((kr <= t_block) & (kr < jnp.inf), np.uint32(1 << r), np.uint32(0))
            w = w | jnp.where((kr > t_block) & (kr < jnp.inf), np.uint32(1 << (r + 16)), np.uint32(0))
        return words.at[c].set(w)

    sets = jax.lax.fori_loop(0, n_chunk, box_sets, jnp.zeros((n_chunk,) + hdx.shape, jnp.uint32))
    near, far = (sets & 0xFFFF).astype(jnp.int32), (sets >> 16).astype(jnp.int32)  # (NW, W)

    # floor (z = 0) and ceiling (z = wall height) inside the house bounds
    t_floor = jnp.where(tan_phi < 0, -ez * inv_tan, jnp.inf)
    # the ceiling plane only where the ray heads towards it (up from inside, down from above the house)
    t_ceil = jnp.where(tan_phi * (scene.wall_height - ez) > 0, (scene.wall_height - ez) * inv_tan, jnp.inf)
    t_plane = jnp.minimum(t_floor, t_ceil)
    px = ox + t_plane * hdx[None, :]
    py = oy + t_plane * hdy[None, :]
    b = scene.bounds
    in_bounds = (px >= b[0]) & (px <= b[2]) & (py >= b[1]) & (py <= b[3])
    t_plane = jnp.where(in_bounds, t_plane, jnp.inf)
    plane_seg = jnp.where(t_floor <= t_ceil, SEG_FLOOR, SEG_CEILING)

    # -- phase 2: per pixel, vertical slab over the near set, K boxes a round ----------
    k = min(config.candidates, n_box)
    low = np.int32((1 << max(1, (k - 1).bit_length())) - 1)  # the slot bits of a packed hit
    box_tab = jnp.stack([lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1], dlo, dhi, scene.box_mask, scene.box_is_wall],
                        axis=-1).astype(jnp.float32)
    box_tab = jnp.concatenate([box_tab, jnp.zeros((1, 8), jnp.float32)])  # row n_box: no box

    def candidates(cand):
        """(K, W) tables of the boxes `cand` (K, W): entry (inf: none), exit, z planes, code (box index |
        entry face axis << 16 | wall << 17)."""
        row = jnp.take(box_tab, cand, axis=0)  # (K, W, 8)
        tx, ty, t0, t1 = _footprint(row[..., 0], row[..., 1], row[..., 2], row[..., 3], ox, oy, ix, iy)
        code = jnp.minimum(cand, n_box - 1) | (ty > tx).astype(jnp.int32) << 16 | (row[..., 7] > 0).astype(jnp.int32) << 17
        return _keep(go, _entry(t0, t1, row[..., 6] > 0), t1, row[..., 4], row[..., 5], code)

    def pixels(c_key, c_t1, c_lo, c_hi, c_code):
        """The nearest of the candidates each pixel hits (H, W): its exact distance (inf: none), and its
        code | entered through the top or bottom << 18."""
        halves = [(0, n_up, c_lo, c_hi), (n_up, config.height, c_hi, c_lo)]  # rays enter z slabs by the bottom / top
        halves = [(inv_tan[r0:r1], a_in, a_out) for r0, r1, a_in, a_out in halves if r1 > r0]
        packed = []
        for it, a_in, a_out in halves:
            best = jnp.full(it.shape, _NO_HIT, jnp.int32)
            for j in range(k):
                enter = jnp.maximum(c_key[j], a_in[j] * it)
                leave = jnp.minimum(c_t1[j], a_out[j] * it)
                hit = (jax.lax.bitcast_convert_type(enter, jnp.int32) & (0x7FFFFFFF & ~low)) | j  # enter >= 0
                best = jnp.minimum(best, jnp.where(leave >= enter, hit, _NO_HIT))
            packed.append(best)
        packed = _keep(go, *packed)
        packed = packed if isinstance(packed, tuple) else (packed,)
        t, code = [], []
        for best, (it, a_in, _) in zip(packed, halves):
            slot = best & low  # the winner again: where it is entered, exactly, and its code
            w_key, w_in, w_code = jnp.full(it.shape, jnp.inf), jnp.zeros(it.shape), jnp.zeros(it.shape, jnp.int32)
            for j in range(k):
                m = slot == j
                w_key, w_in, w_code = jnp.where(m, c_key[j], w_key), jnp.where(m, a_in[j], w_in), jnp.where(m, c_code[j], w_code)
            tz0 = w_in * it
            t.append(jnp.where(best < _FINITE, jnp.maximum(w_key, tz0), jnp.inf))
            code.append(w_code | (tz0 > w_key).astype(jnp.int32) << 18)
        return jnp.concatenate(t), jnp.concatenate(code)

    def step(state):
        """One round: columns that need them take in their far set, then each column's next K boxes are
        tested; a column needs its far set once a ray passes its blocker."""
        near, pending, promoted, t_best, code = state
        near = jnp.where(pending[None, :], far, near)
        promoted = promoted | pending
        cand, near = _keep(go, *_pop_bits(near, k, n_box))
        t_new, code_new = pixels(*candidates(cand))
        better = t_new < t_best
        t_best, code = jnp.where(better, t_new, t_best), jnp.where(better, code_new, code)
        passed = jnp.any(jnp.minimum(t_best, t_plane) > t_block[None, :], axis=0)  # any ray beyond the blocker
        pending = passed & ~promoted & jnp.all(near == 0, axis=0)
        return near, pending, promoted, t_best, code

    none = jnp.zeros(t_block.shape, bool)
    # the first round outside the loop: its results, not constants, are then the loop's initial state
    state = step((near, none, none, jnp.full(tan_phi.shape, jnp.inf), jnp.zeros(tan_phi.shape, jnp.int32)))
    _, _, _, t_best, code = jax.lax.while_loop(lambda s: jnp.any(s[0] != 0) | jnp.any(s[1]), step, state)

    use_box = t_best <= t_plane
    t_h = jnp.where(use_box, t_best, t_plane)
    seg = jnp.where(use_box, code & 0xFFFF, plane_seg)
    seg = jnp.where(jnp.isfinite(t_h), seg, SEG_VOID).astype(jnp.int32)
    t_h = jnp.where(jnp.isfinite(t_h), t_h, 0.0)
    depth = t_h * sec

    # -- phase 3: colour ---------------------------------------------------------------
    hx = ox + t_h * hdx[None, :]
    hy = oy + t_h * hdy[None, :]
    hz = ez + t_h * tan_phi
    face_axis = (code >> 16) & 1  # entry face: 0 -> x face, 1 -> y face
    is_wall = ((code >> 17) & 1 == 1) & (seg >= 0)
    vertical_face = (code >> 18) & 1 == 1
    is_floor = seg == SEG_FLOOR
    room_look = is_wall | is_floor
    # floors and walls look like the room they belong to: the room under a floor hit, and for a
    # wall the room just in front of the hit (on the camera's side); the first room holding it
    back = jnp.where(is_wall, jnp.minimum(t_h, 0.08), 0.0)
    qx, qy = hx - back * hdx[None, :], hy - back * hdy[None, :]
    rect = scene.room_rect
    n_room = rect.shape[0]
    room = jnp.full(seg.shape, n_room, jnp.int32)  # slot n_room: outside every room
    for r in reversed(range(n_room)):
        inside = (qx >= rect[r, 0]) & (qx < rect[r, 2]) & (qy >= rect[r, 1]) & (qy < rect[r, 3]) & scene.room_mask[r]
        room = jnp.where(inside, r, room)
    # colour table of the frame: the floor look of each room slot and of "outside", the same for walls,
    # then the boxes, the ceiling and the void
    n_look = 2 * (n_room + 1)
    ci = jnp.where(room_look, room + jnp.where(is_floor, 0, n_room + 1), n_look + seg)
    ci = jnp.where(seg == SEG_CEILING, n_look + n_box, ci)
    ci = jnp.where(seg == SEG_VOID, n_look + n_box + 1, ci)
    rtype = jnp.clip(scene.room_type, 0, None)
    n_type = len(ROOM_TYPES)
    colours = jnp.concatenate([jnp.asarray(_FLOOR_RGB), jnp.asarray(_WALL_RGB),
                               jnp.asarray([HALLWAY_FLOOR_RGB, (0.85,) * 3, CEILING_RGB, VOID_RGB], jnp.float32),
                               scene.box_rgba[:, :3]])
    pick = jnp.concatenate([rtype, jnp.asarray([2 * n_type]), n_type + rtype, jnp.asarray([2 * n_type + 1]),
                            2 * n_type + 4 + jnp.arange(n_box), jnp.asarray([2 * n_type + 2, 2 * n_type + 3])])
    ci, table = _keep(go, ci, jnp.take(colours, pick, axis=0))
    fpat, wpat = jnp.asarray(_FLOOR_PAT)[rtype], jnp.asarray(_WALL_PAT)[rtype]
    pat = jnp.full(seg.shape, -1, jnp.int32)
    for r in range(n_room):
        pat = jnp.where(ci == r, fpat[r], jnp.where(ci == n_room + 1 + r, wpat[r], pat))
    along = jnp.where(face_axis == 0, hy, hx)  # horizontal coordinate along a wall face
    pf = _pattern(pat, jnp.where(is_floor, hx, along), jnp.where(is_floor, hy, along), hz)
    # shading by face: top faces brightest, y faces darker than x faces, undersides darkest
    shade = jnp.where(face_axis == 0, 0.85, 0.7)
    shade = jnp.where(vertical_face, jnp.where(tan_phi < 0, 1.0, 0.55), shade)
    shade = jnp.where(seg < 0, 1.0, shade)
    # one factor per pixel (a void pixel has depth 0 and shade 1: factor 1)
    f = (jnp.where(room_look, pf, 1.0) * shade) / (1.0 + config.fog * depth)
    rgb = jnp.clip(table[ci] * f[..., None], 0.0, 1.0)
    return Frame(rgb=rgb.astype(jnp.float32), depth=depth.astype(jnp.float32), segmentation=seg)
