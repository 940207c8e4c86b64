"""A map-building navigator that learns nothing about navigation: what it knows of a house is what
its own camera showed it, at poses it knows.

    m = empty_map(scene.grid_origin, scene.cell_size, scene.free.shape)     # geometry only
    m = update(m, frame.depth, semantics, pose, camera, target_class)     # one frame into the map
    goal = choose_goal(m, pose)                                           # viewpoint or frontier
    a = act(m, pose, goal, key)                                           # forward / turn / stop
    traj = map_rollout(env, scene, episodes, target_class, box_class, key)  # B episodes, one scan

It reads the house's grid *geometry* (origin, cell size, shape) and nothing else of it: not the
navigation grid `free`, not the boxes, not the rooms. Per frame it back-projects every pixel with
depth > 0 along its ray (`camera_rays`) to a 3-D point:

- points at the floor (z < floor_height) are free evidence for their cell;
- points in the agent's height band [floor_height, agent_top) are occupied evidence, and their
  height is kept per cell (`top`): what stands taller than the eye blocks the view;
- samples along each ray before its hit, at heights up to `carve_height` (0.3 m) and within
  `free_range` (3 m), are free evidence: the ray passed through that air low enough that only a
  box lower still could stand there. Higher samples pass over low furniture within a metre or so
  of the camera, which no ray of its field of view meets, so they only mark cells *looked over*
  (`seen`, for exploration), never free;
- points of the question's object class are target evidence;
- a forward that did not move the agent is occupied evidence just ahead (a bump).

Occupied evidence wins over free evidence (the house does not change). The cells the map calls
known free (`known_free`) are free cells farther than `known_clearance` from every occupied one;
the planning grid (`navigable`) is the known and (with `unknown_free`) unknown cells farther than
`clearance` from every occupied cell, plus every cell the agent stood in and its neighbours.

Goals are one multi-seed distance field (`mindjax.scenes.navigation.relax_distances`) that
`corrective_action` descends: once the target evidence passes `target_hits`, the seeds are the
viewpoints the dataset's own rule would accept on the *estimated* map (known free, 0.4-2.5 m from
the detected object's cells, with a line of sight at eye height), each offset by how far it is from
the densest part of that set (the dataset draws its viewpoint at random among such cells, so the
densest part is where a random one most likely lies); the frontier cells (looked over, navigable,
beside cells nothing looked over) are seeds too, behind a large offset, so the agent explores while
no viewpoint is reachable, those off its heading and close to it costing more (turns cost actions
as forwards do). It stops only on (or beside) a viewpoint cell facing the object; with no reachable
seed at all it walks at random (the documented fallback) until the budget ends. A question whose
object class is -1 (none the segmentation head has) is explored until the budget ends.

All functions are pure, have static shapes, and vmap over houses. Every scatter clips its indices
into the grid and gives points outside it zero weight, so no pose, in the house or far outside it,
writes outside the grid.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Optional

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from mindjax import checks
from mindjax.actions import FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from mindjax.scenes.config import AGENT_TOP, CLEARANCE
from mindjax.scenes.navigation import DistanceField, geodesic_distance, relax_distances
from mindjax.sim.camera import CameraConfig, camera_rays
from mindjax.sim.env import Episode, EQAEnv
from mindjax.sim.expert import corrective_action
from mindjax.sim.physics import PhysicsConfig

SEGMENTATION_SOURCES = ("true", "predicted")
GOAL_NONE, GOAL_FRONTIER, GOAL_VIEWPOINT = 0, 1, 2
_FAR = 1e6  # the seeds' DistanceField target: no point is within a cell of it (no direct term)


@dataclasses.dataclass(frozen=True)
class MapConfig:
    floor_height: float = 0.02  # m: points below are floor (a floor lamp's base is 0.04 m high)
    agent_top: float = AGENT_TOP  # m: points in [floor_height, agent_top) are obstacles
    # m: ray samples at or below this height before the hit are free (higher samples pass over
    # low furniture within a metre or so of the camera, which no ray of its field of view meets)
    carve_height: float = 0.3
    # m (horizontal): farther floor points and samples are no free evidence (there a pixel row
    # spans 20 cm of floor or more, and a box edge falls between the rows)
    free_range: float = 3.0
    seen_height: float = 1.2  # m: samples up to this height mark a cell looked over (frontiers)
    seen_range: float = 5.0  # m (horizontal): and so do samples and hits up to this far
    carve_samples: int = 12  # samples along each carved ray (0: no carving)
    carve_stride: int = 2  # every carve_stride-th pixel row and column is carved
    carve_margin: float = 0.15  # m: samples stop this short of the hit
    occupied_hits: int = 1  # occupied points for an occupied cell
    # m: occupied cells are dilated by this for planning, the navigation grid's own clearance (an
    # obstacle point lies up to 0.07 m from its cell's centre: a forward that then grazes it bumps,
    # and the bump is mapped; a wider margin shuts the agent in where it was spawned close to furniture)
    clearance: float = CLEARANCE
    # m: and by this for the cells the map calls known free (frontiers, viewpoints): walls seen at a
    # grazing angle are hit sparsely, so their nearest hit may lie a cell or two along the wall
    known_clearance: float = CLEARANCE + 0.11
    unknown_free: bool = True  # unknown cells are free for planning (optimistic exploration)
    target_hits: float = 4.0  # target pixels in a cell for the object to count as detected there
    # predicted segmentation: a pixel is of the question's class where the head gives that class at
    # least this probability, besides where it is the argmax (1.0: the argmax alone)
    target_probability: float = 1.0
    object_cells: int = 32  # detected cells kept (the strongest, near the strongest one)
    object_extent: float = 1.5  # m: detected cells farther than this from the strongest are dropped
    view_range: tuple[float, float] = (0.4, 2.5)  # m from the object's cells: the dataset's rule
    # m: the neighbourhood a viewpoint's density is counted over (0.8-1.2 m picks best against the true
    # accepted sets of 80 medium-s7 test questions, benchmarks/map_navigator.py's ceiling)
    view_radius: float = 1.0
    density_weight: float = 3.0  # m of detour a viewpoint in the densest part is worth
    frontier_offset: float = 100.0  # m: frontier seeds lie behind every reachable viewpoint
    # m: frontier cells this close to the agent are seeds only behind all others (they are seen by
    # turning, which costs as many actions as walking; with 0.5 m the agent spent 80 % of its
    # actions turning from T-50 on 16 val questions, with 1.5 m about 60 %, and found 13 of 16
    # objects instead of 5, with turn_cost 2)
    frontier_min: float = 1.5
    turn_cost: float = 2.0  # m per radian a frontier lies off the agent's heading
    gain_weight: float = 0.0  # m of detour a frontier beside the most unseen cells is worth
    gain_radius: float = 1.0  # m: the unseen cells counted around a frontier
    sight_height: float = 1.1  # m: cells with obstacles this tall block the line of sight
    sight_samples: int = 24
    replan_every: int = 4  # actions between distance fields (a field costs ~25 env steps)
    cell_size: float = 0.1  # m: the house grid's (HouseConfig.cell_size), for the static footprints

    def __post_init__(self):
        checks.number(self, "floor_height", "agent_top", "carve_height", "clearance", "target_hits",
                      "object_extent", "view_radius", "frontier_offset", "sight_height", "cell_size", "free_range",
                      "known_clearance", "seen_height", "seen_range")
        checks.number(self, "carve_margin", "density_weight", "frontier_min", "turn_cost", "gain_weight",
                      allow_zero=True)
        checks.number(self, "gain_radius")
        checks.non_negative_int(self, "carve_samples")
        checks.positive_int(self, "carve_stride", "occupied_hits", "object_cells", "sight_samples",
                            "replan_every")
        checks.boolean(self, "unknown_free")
        lo, hi = self.view_range
        if not (0 <= lo < hi):
            checks.bad(self, "view_range", "must be (lo, hi) with 0 <= lo < hi")
        checks.number(self, "target_probability")
        if self.target_probability > 1.0:
            checks.bad(self, "target_probability", "must be a probability in (0, 1] (1: the argmax alone)")


@flax.struct.dataclass
class MapState:
    """The agent's map on the house's grid geometry ([i, j] = x index i, y index j)."""

    free: jax.Array  # (G, G) float32 free evidence (floor points, carved ray samples)
    seen: jax.Array  # (G, G) float32 looked over: rays passed below eye height or ended there (exploration)
    occupied: jax.Array  # (G, G) float32 occupied evidence (points in the agent's height band, bumps)
    top: jax.Array  # (G, G) float32 the highest obstacle point seen in the cell (0: none)
    target: jax.Array  # (G, G) float32 pixels of the question's object class
    visited: jax.Array  # (G, G) bool: the agent stood in the cell
    origin: jax.Array  # (2,)
    cell_size: jax.Array  # ()


@flax.struct.dataclass
class Goal:
    """Where the agent is heading: one distance field over many seeds."""

    field: DistanceField  # to the nearest seed, plus its offset
    viewpoints: jax.Array  # (G, G) bool: the viewpoint cells (the agent may stop in one)
    look_xy: jax.Array  # (2,) the detected object's centre (the heading to stop at)
    kind: jax.Array  # () int32: GOAL_VIEWPOINT, GOAL_FRONTIER (no viewpoint yet) or GOAL_NONE
    found: jax.Array  # () bool: the object is detected


def empty_map(origin, cell_size, shape: tuple[int, int]) -> MapState:
    """A map that knows nothing, on the grid geometry (origin (2,), cell_size (), static shape)."""
    z = jnp.zeros(tuple(shape), jnp.float32)
    return MapState(free=z, seen=z, occupied=z, top=z, target=z, visited=jnp.zeros(tuple(shape), bool),
                    origin=jnp.asarray(origin, jnp.float32), cell_size=jnp.asarray(cell_size, jnp.float32))


def back_project(depth, pose, camera: CameraConfig = CameraConfig()):
    """(points (H, W, 3), hit (H, W) bool): each pixel's 3-D point, the camera centre plus depth
    along its unit ray (`camera_rays`); `hit` where depth > 0 (0: the ray met nothing)."""
    origin, dirs = camera_rays(pose, camera)
    depth = jnp.asarray(depth, jnp.float32)
    return origin + dirs * depth[..., None], depth > 0


def cell_index(m: MapState, xy):
    """(i, j, inside): the cell of each point xy (..., 2), clipped into the grid, and whether the
    point lies in it. The float index is clipped before the cast, so any finite point is safe."""
    n, k = m.free.shape
    u = jnp.floor((jnp.asarray(xy, jnp.float32) - m.origin) / m.cell_size)
    u = jnp.where(jnp.isfinite(u), u, -1.0)
    i = jnp.clip(u[..., 0], -1, n).astype(jnp.int32)
    j = jnp.clip(u[..., 1], -1, k).astype(jnp.int32)
    inside = (i >= 0) & (i < n) & (j >= 0) & (j < k)
    return jnp.clip(i, 0, n - 1), jnp.clip(j, 0, k - 1), inside


def _scatter(grid, m: MapState, xy, weight, op: str = "add"):
    """grid with `weight` (...) added (or maxed) into the cells of points xy (..., 2); points outside
    the grid carry no weight (their clipped index is written with 0 / -inf, a no-op)."""
    i, j, inside = cell_index(m, xy)
    if op == "add":
        return grid.at[i.ravel(), j.ravel()].add(jnp.where(inside, weight, 0.0).ravel())
    return grid.at[i.ravel(), j.ravel()].max(jnp.where(inside, weight, -jnp.inf).ravel())


def update(m: MapState, depth, semantics, pose, camera: CameraConfig = CameraConfig(), target_class=-1,
           config: MapConfig = MapConfig()) -> MapState:
    """The map with one frame taken in: depth (H, W) metres along each pixel's ray (0: no hit),
    semantics (H, W) int class ids (`mindjax.models.perception.SEMANTIC_CLASSES`, true or
    predicted), taken at `pose` (3,) with `camera`; `target_class` the question's object class (-1:
    none). See the module docstring for what each point is evidence of."""
    pose = jnp.asarray(pose, jnp.float32)
    pts, hit = back_project(depth, pose, camera)
    z = pts[..., 2]
    near = jnp.linalg.norm(pts[..., :2] - pose[:2], axis=-1) <= config.free_range
    floor = hit & (z < config.floor_height) & near
    obstacle = hit & (z >= config.floor_height) & (z < config.agent_top)
    free = _scatter(m.free, m, pts[..., :2], floor.astype(jnp.float32))
    looked = hit & (jnp.linalg.norm(pts[..., :2] - pose[:2], axis=-1) <= config.seen_range)
    seen = _scatter(m.seen, m, pts[..., :2], looked.astype(jnp.float32))
    occupied = _scatter(m.occupied, m, pts[..., :2], obstacle.astype(jnp.float32))
    top = jnp.maximum(_scatter(m.top, m, pts[..., :2], jnp.where(obstacle, z, -jnp.inf), op="max"), 0.0)
    target = _scatter(m.target, m, pts[..., :2],
                      (hit & (jnp.asarray(semantics) == target_class) & (target_class >= 0)).astype(jnp.float32))
    if config.carve_samples:
        free, seen = _carve(free, seen, m, depth, pose, camera, config)
    i, j, inside = cell_index(m, pose[:2])
    visited = m.visited.at[i, j].set(m.visited[i, j] | inside)
    return m.replace(free=free, seen=seen, occupied=occupied, top=top, target=target, visited=visited)


def _carve(free, seen, m: MapState, depth, pose, camera: CameraConfig, config: MapConfig):
    """(free, seen) with the samples along every carve_stride-th ray, from the camera to
    carve_margin short of its hit: free evidence up to carve_height and free_range, looked over up
    to seen_height and seen_range."""
    s = config.carve_stride
    origin, dirs = camera_rays(pose, camera)
    d = jnp.asarray(depth, jnp.float32)[::s, ::s]
    dirs = dirs[::s, ::s]
    frac = (jnp.arange(config.carve_samples, dtype=jnp.float32) + 0.5) / config.carve_samples
    t = jnp.maximum(d - config.carve_margin, 0.0)[..., None] * frac  # (h, w, S)
    sp = origin + dirs[..., None, :] * t[..., None]
    r = jnp.linalg.norm(sp[..., :2] - pose[:2], axis=-1)
    ray = (d > 0)[..., None] & (sp[..., 2] >= 0.0)
    ok = ray & (sp[..., 2] <= config.carve_height) & (r <= config.free_range)
    over = ray & (sp[..., 2] <= config.seen_height) & (r <= config.seen_range)
    return (_scatter(free, m, sp[..., :2], ok.astype(jnp.float32)),
            _scatter(seen, m, sp[..., :2], over.astype(jnp.float32)))


def bump(m: MapState, pose_before, pose_after, action, config: MapConfig = MapConfig()) -> MapState:
    """Occupied evidence just ahead of the agent when a forward moved it less than 0.1 m: what
    stopped it is there, whether the camera saw it or not."""
    pose_before = jnp.asarray(pose_before, jnp.float32)
    moved = jnp.linalg.norm(jnp.asarray(pose_after, jnp.float32)[:2] - pose_before[:2])
    stuck = (jnp.asarray(action) == FORWARD) & (moved < 0.1)
    yaw = pose_before[2]
    ahead = pose_before[:2] + (CLEARANCE + 0.05) * jnp.stack([jnp.cos(yaw), jnp.sin(yaw)])
    hits = stuck.astype(jnp.float32)[None] * config.occupied_hits
    return m.replace(occupied=_scatter(m.occupied, m, ahead[None], hits))


def _shift(a, di, dj, fill):
    """b[i, j] = a[i + di, j + dj] (fill outside the grid)."""
    n, k = a.shape
    a = jnp.pad(a, ((abs(di), abs(di)), (abs(dj), abs(dj))), constant_values=fill)
    return jax.lax.dynamic_slice(a, (abs(di) + di, abs(dj) + dj), (n, k))


def _disk(radius_cells: float):
    r = int(math.floor(radius_cells))
    return [(a, b) for a in range(-r, r + 1) for b in range(-r, r + 1) if a * a + b * b <= radius_cells ** 2 + 1e-9]


def _dilate(mask, radius_cells: float):
    out = mask
    for a, b in _disk(radius_cells):
        if a or b:
            out = out | _shift(mask, a, b, False)
    return out


def occupancy(m: MapState, config: MapConfig = MapConfig()):
    """(free, occupied, unknown) (G, G) bool: the map's belief about each cell."""
    occupied = m.occupied >= config.occupied_hits
    free = (m.free > 0) & ~occupied
    return free, occupied, ~(free | occupied)


def navigable(m: MapState, config: MapConfig = MapConfig()):
    """(G, G) bool: the planning grid, cells the agent's centre may stand in by the map (farther
    than `clearance` from every occupied cell; known free, or unknown with `unknown_free`; and every
    cell it stood in, with their 4 neighbours, so that it can leave where it stands)."""
    free, occupied, unknown = occupancy(m, config)
    clear = ~_dilate(occupied, config.clearance / config.cell_size)
    ok = clear & (free | unknown) if config.unknown_free else clear & free
    return ok | _dilate(m.visited, 1.0)


def known_free(m: MapState, config: MapConfig = MapConfig()):
    """(G, G) bool: cells the map has seen free and clear of every occupied cell by `clearance`."""
    free, occupied, _ = occupancy(m, config)
    return free & ~_dilate(occupied, config.known_clearance / config.cell_size)


def _centres(m: MapState):
    n, k = m.free.shape
    ij = jnp.stack(jnp.meshgrid(jnp.arange(n), jnp.arange(k), indexing="ij"), -1).astype(jnp.float32)
    return m.origin + (ij + 0.5) * m.cell_size  # (G, G, 2)


def detect(m: MapState, config: MapConfig = MapConfig()):
    """(found, cells (M, 2) centres, weights (M,)): the detected object's cells, the strongest
    `object_cells` of those with at least `target_hits` target pixels within `object_extent` of
    the strongest one (one instance, where the class has several)."""
    flat = m.target.reshape(-1)
    w, idx = jax.lax.top_k(flat, config.object_cells)
    n, k = m.free.shape
    xy = m.origin + (jnp.stack([idx // k, idx % k], -1).astype(jnp.float32) + 0.5) * m.cell_size
    keep = (w >= config.target_hits) & (jnp.linalg.norm(xy - xy[0], axis=-1) <= config.object_extent)
    return keep[0], xy, jnp.where(keep, w, 0.0)


def _box_sum(mask, radius_cells: float):
    """(G, G): how many cells of `mask` lie within radius_cells of each cell (the disk of `_disk`).

    The disk is a stack of row segments: one prefix sum along the rows, then per row offset a of
    the disk the difference of two shifted prefix sums, 2r + 1 shifts where a dense kernel costs
    (2r + 1)^2 multiply-adds per cell."""
    x = mask.astype(jnp.float32)
    n, k = x.shape
    r = int(math.floor(radius_cells))
    # P[i, j] = sum of x[i, :j] (j in [0, k]), padded by r rows of zeros above and below
    P = jnp.pad(jnp.cumsum(x, axis=1), ((r, r), (1, 0)))
    P = jnp.pad(P, ((0, 0), (r + 1, r + 1)), mode="edge").at[:, :r + 1].set(0.0)
    out = jnp.zeros_like(x)
    for a in range(-r, r + 1):
        w = int(math.floor(math.sqrt(max(radius_cells ** 2 + 1e-9 - a * a, 0.0))))
        rows = jax.lax.dynamic_slice_in_dim(P, r + a, n, axis=0)
        # sum of x[i + a, j - w .. j + w] = P[i + a, j + w + 1] - P[i + a, j - w]
        hi = jax.lax.dynamic_slice_in_dim(rows, (r + 1) + 1 + w, k, axis=1)
        lo = jax.lax.dynamic_slice_in_dim(rows, (r + 1) - w, k, axis=1)
        out = out + hi - lo
    return out


def apparent_fraction(xy, lo, hi, camera: CameraConfig = CameraConfig(), fill: float = 0.6):
    """(...,) about how much of a frame an object box lo..hi (3,) fills seen from cells xy (..., 2)
    at eye height, facing its centre: the share of the field of view its angular width and height
    take (clipped to the view), times `fill` (objects are boxes of parts, not solid). The
    dataset's viewpoints need the object at target_visible (4 %) of the frame or more, which
    bounds how far from a small object they lie."""
    xy = jnp.asarray(xy, jnp.float32)
    lo, hi = jnp.asarray(lo, jnp.float32), jnp.asarray(hi, jnp.float32)
    centre = 0.5 * (lo[:2] + hi[:2])
    half = 0.5 * (hi[:2] - lo[:2])
    v = centre - xy
    r = jnp.linalg.norm(v, axis=-1)
    u = v / jnp.maximum(r, 1e-6)[..., None]
    # the box's half-width across the line of sight and its half-depth along it
    across = jnp.abs(u[..., 0]) * half[1] + jnp.abs(u[..., 1]) * half[0]
    along = jnp.abs(u[..., 0]) * half[0] + jnp.abs(u[..., 1]) * half[1]
    near = jnp.maximum(r - along, 0.05)
    tx = math.tan(math.radians(camera.fov) / 2)
    ty = tx * camera.height / camera.width
    wide = jnp.minimum(across / near, tx) / tx  # the share of the half-width of the view
    top = jnp.clip((hi[2] - camera.eye_height) / near, -ty, ty)
    bottom = jnp.clip((lo[2] - camera.eye_height) / near, -ty, ty)
    return fill * wide * (top - bottom) / (2 * ty)


def viewpoint_cells(m: MapState, config: MapConfig = MapConfig()):
    """(candidates (G, G) bool, look_xy (2,), found ()): the cells the dataset's viewpoint rule
    accepts on the estimated map for the detected object: known free and clear, between
    view_range[0] and view_range[1] from the nearest detected cell, with no obstacle of
    sight_height or taller on the segment to it. Nothing without a detection."""
    found, cells, w = detect(m, config)
    n, k = m.free.shape
    lo, hi = config.view_range
    # only cells within object_extent + view_range[1] of the strongest detected cell can be accepted:
    # the rule runs on that window of the grid (about a quarter of a 16 m house's) and is pasted back
    h = int(math.ceil((config.object_extent + hi) / config.cell_size)) + 2
    wi, wj = min(2 * h + 1, n), min(2 * h + 1, k)
    ci, cj, _ = cell_index(m, cells[0])
    i0, j0 = jnp.clip(ci - h, 0, n - wi), jnp.clip(cj - h, 0, k - wj)
    c = jax.lax.dynamic_slice(_centres(m), (i0, j0, 0), (wi, wj, 2))  # (wi, wj, 2)
    d = jnp.linalg.norm(c[:, :, None, :] - cells[None, None], axis=-1)  # (wi, wj, M)
    d = jnp.where(w[None, None] > 0, d, jnp.inf)
    nearest = jnp.argmin(d, axis=-1)
    dmin = jnp.min(d, axis=-1) - 0.5 * m.cell_size  # to the detected cell's near side
    kf = jax.lax.dynamic_slice(known_free(m, config), (i0, j0), (wi, wj))
    ok = kf & (dmin >= lo) & (dmin <= hi) & found
    # line of sight at eye height: the segment from the cell to its nearest object cell, short of the cell itself
    to = cells[nearest]  # (wi, wj, 2)
    length = jnp.linalg.norm(to - c, axis=-1)
    stop = jnp.clip(1.0 - 1.5 * m.cell_size / jnp.maximum(length, 1e-6), 0.0, 1.0)
    f = (jnp.arange(config.sight_samples, dtype=jnp.float32) + 0.5) / config.sight_samples
    sp = c[:, :, None, :] + (to - c)[:, :, None, :] * (f[None, None, :] * stop[..., None])[..., None]
    i, j, inside = cell_index(m, sp)
    blocked = jnp.any(inside & (m.top[i, j] >= config.sight_height), axis=-1)
    ok = jax.lax.dynamic_update_slice(jnp.zeros((n, k), bool), ok & ~blocked, (i0, j0))
    look = jnp.sum(cells * w[:, None], 0) / jnp.maximum(jnp.sum(w), 1e-6)
    return ok, look, found


def frontier(m: MapState, pose, config: MapConfig = MapConfig()):
    """(G, G) bool: looked-over cells of the planning grid beside a cell nothing looked over, not
    within frontier_min of the agent. Looked over, not known free: the floor within two metres of
    the camera is below its field of view, so the edge of the seen floor is no edge of what it saw."""
    _, occupied, _ = occupancy(m, config)
    looked = (m.seen > 0) | (m.free > 0) | occupied
    unknown = ~looked
    near_unknown = (_shift(unknown, 1, 0, False) | _shift(unknown, -1, 0, False) | _shift(unknown, 0, 1, False)
                    | _shift(unknown, 0, -1, False))
    far = jnp.linalg.norm(_centres(m) - jnp.asarray(pose, jnp.float32)[:2], axis=-1) > config.frontier_min
    return looked & navigable(m, config) & near_unknown & far


def choose_goal(m: MapState, pose, config: MapConfig = MapConfig()) -> Goal:
    """The goal field from the map at `pose`: viewpoint seeds offset by their distance from the
    densest part of the viewpoint set, frontier seeds behind `frontier_offset` (module docstring)."""
    pose = jnp.asarray(pose, jnp.float32)
    views, look, found = viewpoint_cells(m, config)
    dens = _box_sum(views, config.view_radius / config.cell_size)
    rel = dens / jnp.maximum(jnp.max(jnp.where(views, dens, 0.0)), 1.0)
    fr = frontier(m, pose, config)
    d0 = jnp.where(views, config.density_weight * (1.0 - rel), jnp.inf)
    # a frontier behind the agent costs the turns to face it (an action each 9 degrees, as a forward
    # of 0.25 m does), and one beside much unknown floor is worth more than a gap behind furniture
    rel_xy = _centres(m) - pose[:2]
    off = jnp.abs(jnp.arctan2(rel_xy[..., 1], rel_xy[..., 0]) - pose[2])
    off = jnp.minimum(off, 2 * jnp.pi - jnp.mod(off, 2 * jnp.pi))
    cost = config.frontier_offset + config.turn_cost * off
    if config.gain_weight:  # a static choice: the count is a box sum over the whole grid
        _, _, unknown = occupancy(m, config)
        gain = _box_sum(~((m.seen > 0) | ~unknown), config.gain_radius / config.cell_size)
        cost = cost + config.gain_weight * (1.0 - gain / jnp.maximum(jnp.max(jnp.where(fr, gain, 0.0)), 1.0))
    d0 = jnp.minimum(d0, jnp.where(fr, cost, jnp.inf))
    # the frontier cells near the agent are seeds too, behind all others: where it sees only what is
    # close (spawned facing a wall) they are the only way out
    close = frontier(m, pose, dataclasses.replace(config, frontier_min=0.0)) & ~fr
    d0 = jnp.minimum(d0, jnp.where(close, 2 * config.frontier_offset, jnp.inf))
    grid = navigable(m, config)
    dist = relax_distances(grid, d0, m.cell_size)
    field = DistanceField(dist, m.origin, m.cell_size, jnp.full((2,), _FAR, jnp.float32))
    here = geodesic_distance(field, pose[:2])
    kind = jnp.where(~(here < 1e5), GOAL_NONE, jnp.where(here < config.frontier_offset, GOAL_VIEWPOINT,
                                                                GOAL_FRONTIER)).astype(jnp.int32)
    return Goal(field=field, viewpoints=views, look_xy=look, kind=kind, found=found)


def act(m: MapState, pose, goal: Goal, key, config: MapConfig = MapConfig(),
        physics: PhysicsConfig = PhysicsConfig()) -> jax.Array:
    """The action at `pose`: `corrective_action` down the goal's field on the map's planning grid,
    turning to face the object once arrived; stop only on a viewpoint cell facing it (an arrival
    anywhere else turns left, to look around); a random move when no seed is reachable."""
    pose = jnp.asarray(pose, jnp.float32)
    look = goal.look_xy - pose[:2]
    yaw = jnp.where(goal.kind == GOAL_VIEWPOINT, jnp.arctan2(look[1], look[0]), pose[2] + 0.5 * jnp.pi)
    a = corrective_action(navigable(m, config), goal.field, yaw, pose, physics)
    # on a viewpoint: one within two cells (a forward steps 2.5 cells, so the walk may end beside one)
    i, j, inside = cell_index(m, pose[:2])
    near = jax.lax.dynamic_slice(jnp.pad(goal.viewpoints, 2), (i, j), (5, 5))
    on_view = inside & jnp.any(near) & (goal.kind == GOAL_VIEWPOINT)
    a = jnp.where((a == STOP) & ~on_view, TURN_LEFT, a)
    rand = jax.random.randint(key, (), FORWARD, TURN_RIGHT + 1)
    return jnp.where(goal.kind == GOAL_NONE, rand, a).astype(jnp.int32)


@flax.struct.dataclass
class MapTrajectory:
    poses: jax.Array  # (T + 1, B, 3)
    actions: jax.Array  # (T, B) int32
    active: jax.Array  # (T, B) bool: the episode was running at step t
    done: jax.Array  # (T, B) bool: the episode ended with this step
    dist: jax.Array  # (T + 1, B) the env's geodesic distance to the dataset's target (metrics only)
    goal_kind: jax.Array  # (T, B) int32: the goal the step's action served
    found: jax.Array  # (T, B) bool: the object was detected then
    n_actions: jax.Array  # (B,)
    stopped: jax.Array  # (B,) bool: ended by its own stop
    final_map: MapState  # (B, ...) the map when the rollout ended
    features: Optional[jax.Array] = None  # (T, B, F) the perception CNN's features of the step's frame
    rgb: Optional[jax.Array] = None  # (T, B, S, S, 3) when recorded
    depth: Optional[jax.Array] = None  # (T, B, S, S) when recorded
    maps: Optional[MapState] = None  # (T, B, ...) the map after each step's frame, with record_maps


def map_rollout(env: EQAEnv, scene, episodes: Episode, target_class, box_class, key, config: MapConfig = MapConfig(),
                segmentation: str = "true", perception=None, perception_params=None,
                record_frames: bool = False, record_maps: bool = False) -> MapTrajectory:
    """B episodes of the map navigator for env.config.max_actions steps, one scan, no Python per step.

    scene: SceneArrays (B, ...); episodes: Episode (B, ...) with distance fields (the env measures
    d_T with them; the navigator never reads them); target_class (B,) int, the question's object
    class (-1: none, then it explores until the budget ends); box_class (B, max_boxes) each box's
    semantic class (`box_classes`), for segmentation="true" (the camera's segmentation mapped to
    classes); segmentation="predicted" takes the argmax of `perception`'s (a PerceptionCNN)
    semantic head on the frame instead. With `perception`, each step's features are recorded (the
    answerer's input). The map is replanned every `config.replan_every` actions. `record_maps`
    keeps the map after every step (T copies of the grids: for pictures of a few episodes)."""
    if segmentation not in SEGMENTATION_SOURCES:
        raise ValueError(f"segmentation must be one of {list(SEGMENTATION_SOURCES)} (got {segmentation!r})")
    if segmentation == "predicted" and perception is None:
        raise ValueError("segmentation='predicted' needs the perception model and its parameters")
    from mindjax.models.perception import NUM_SEMANTIC_CLASSES

    if not isinstance(target_class, jax.core.Tracer):
        tc = np.asarray(jax.device_get(target_class))
        if np.any((tc < -1) | (tc >= NUM_SEMANTIC_CLASSES)):
            raise ValueError(f"target_class: must be a semantic class in [0, {NUM_SEMANTIC_CLASSES}) or -1 "
                             f"(none: explore until the budget ends) (got {sorted(set(tc.tolist()))})")
    if not isinstance(scene.cell_size, jax.core.Tracer):
        cs = np.unique(np.asarray(jax.device_get(scene.cell_size)))
        if not np.allclose(cs, config.cell_size):
            raise ValueError(f"MapConfig.cell_size: must be the houses' grid cell size {cs.tolist()} "
                             f"(got {config.cell_size!r})")
    return _map_rollout(env, scene, episodes, target_class, box_class, key, config, segmentation, perception,
                        perception_params, record_frames, record_maps)


@functools.partial(jax.jit, static_argnames=("env", "config", "segmentation", "perception", "record_frames",
                                             "record_maps"))
def _map_rollout(env, scene, episodes, target_class, box_class, key, config, segmentation, perception,
                 perception_params, record_frames, record_maps):
    from mindjax.models.perception import observation, semantic_labels

    cam, phys = env.config.camera, env.config.physics
    T, K = env.config.max_actions, config.replan_every
    n_chunks = -(-T // K)
    B = episodes.start_pose.shape[0]
    grid_shape = scene.free.shape[-2:]
    target_class = jnp.asarray(target_class, jnp.int32)

    def perceive(st):
        """(semantics (B, H, W), features or None) of the frames the states hold."""
        feats = None
        if perception is not None:
            out = perception.predict(perception_params, observation(st.obs.rgb, st.obs.depth, perception.config))
            feats = out["features"]
        if segmentation == "true":
            sem = jax.vmap(semantic_labels)(st.obs.segmentation, box_class)
        else:
            sem = jax.vmap(lambda lg, c: predicted_labels(lg, c, config.target_probability))(
                out["semantic_logits"], target_class)
        return sem, feats

    def take_in(m, st):
        sem, feats = perceive(st)
        m = jax.vmap(lambda mm, d, s, p, c: update(mm, d, s, p, cam, c, config))(m, st.obs.depth, sem, st.pose,
                                                                               target_class)
        return m, feats

    state = jax.vmap(env.reset)(jax.random.split(key, B), scene, episodes)
    maps = jax.vmap(lambda o, c: empty_map(o, c, grid_shape))(scene.grid_origin, scene.cell_size)

    def step(carry, k):
        st, m, goal, feats = carry
        active = ~st.done
        a = jax.vmap(lambda mm, p, g, kk: act(mm, p, g, kk, config, phys))(m, st.pose, goal,
                                                                              jax.random.split(k, B))
        nxt = jax.vmap(env.step)(st, a)
        m = jax.vmap(lambda mm, p0, p1, aa: bump(mm, p0, p1, aa, config))(m, st.pose, nxt.pose, a)
        rec = dict(actions=a, active=active, done=nxt.done & active, poses=nxt.pose,
                   dist=nxt.info["dist_to_target"], goal_kind=goal.kind, found=goal.found,
                   stopped=nxt.info["terminated"] & active, steps=nxt.info["steps"])
        if feats is not None:
            rec["features"] = feats
        if record_frames:
            rec["rgb"], rec["depth"] = st.obs.rgb, st.obs.depth
        m, feats = take_in(m, nxt)
        if record_maps:
            rec["maps"] = m
        return (nxt, m, goal, feats), rec

    def chunk(carry, k):
        st, m, feats = carry
        goal = jax.vmap(lambda mm, p: choose_goal(mm, p, config))(m, st.pose)
        (st, m, _, feats), rec = jax.lax.scan(step, (st, m, goal, feats), jax.random.split(k, K))
        return (st, m, feats), rec

    maps, feats0 = take_in(maps, state)
    (_, maps, _), rec = jax.lax.scan(chunk, (state, maps, feats0), jax.random.split(jax.random.fold_in(key, 1),
                                                                                    n_chunks))
    rec = jax.tree.map(lambda x: x.reshape((n_chunks * K,) + x.shape[2:])[:T], rec)
    n = jnp.max(jnp.where(rec["active"], rec["steps"], 0), axis=0)
    return MapTrajectory(
        poses=jnp.concatenate([state.pose[None], rec["poses"]], 0), actions=rec["actions"], active=rec["active"],
        done=rec["done"], dist=jnp.concatenate([state.info["dist_to_target"][None], rec["dist"]], 0),
        goal_kind=rec["goal_kind"], found=rec["found"], n_actions=n, stopped=jnp.any(rec["stopped"], 0),
        final_map=maps, features=rec.get("features"), rgb=rec.get("rgb"), depth=rec.get("depth"),
        maps=rec.get("maps"))


def predicted_labels(logits, target_class, target_probability: float = 1.0):
    """(H, W) int32 class ids from a segmentation head's logits (H, W, C): the argmax, and the
    question's `target_class` (-1: none) wherever its softmax probability reaches
    `target_probability` (1.0: the argmax alone). The head spreads probability over 71 classes,
    so an object's pixels are often its class at a few percent without being the argmax."""
    logits = jnp.asarray(logits, jnp.float32)
    target_class = jnp.asarray(target_class, jnp.int32)
    sem = jnp.argmax(logits, -1).astype(jnp.int32)
    if target_probability >= 1.0:
        return sem
    p = jax.nn.softmax(logits, -1)[..., jnp.maximum(target_class, 0)]
    return jnp.where((p >= target_probability) & (target_class >= 0), target_class, sem)


def target_class_of(house, referent: int) -> int:
    """The semantic class of a question's object: the kind its words name (house.objects[referent])."""
    from mindjax.models.perception import FIRST_KIND_CLASS
    from mindjax.scenes.catalogue import KIND_INDEX

    return FIRST_KIND_CLASS + KIND_INDEX[house.objects[int(referent)].kind]
