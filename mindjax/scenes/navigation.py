"""Navigation: the occupancy grid of the free floor and geodesic distance fields.

The grid is built once per house in NumPy. Distance fields are computed and
read in JAX, so they can be made and looked up inside jit:

    df = distance_field(scene.free, scene.grid_origin, scene.cell_size, target_xy)
    d = geodesic_distance(df, xy)

Moves on the grid are 8-connected (cost 1 or sqrt 2 cells) and never cut the
corner of a blocked cell; free space is connected in that sense exactly when
it is 4-connected, which `n_components` counts.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import scipy.ndimage

SQRT2 = float(np.sqrt(2.0))
# (di, dj, cost in cells) of the 8 moves
MOVES = tuple((di, dj, SQRT2 if di and dj else 1.0) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj)


def occupancy_grid(box_center, box_half, house_rect, origin, cell, shape, radius, agent_top):
    """free[i, j]: can the agent's centre stand at the centre of cell (i, j)?

    A cell is blocked if it lies outside `house_rect` (x0, y0, x1, y1) or within
    `radius` of the footprint of a box whose height range meets [0, agent_top).
    """
    nx, ny = shape
    xs = origin[0] + (np.arange(nx) + 0.5) * cell
    ys = origin[1] + (np.arange(ny) + 0.5) * cell
    free = np.ones(shape, bool)
    free &= ((xs >= house_rect[0]) & (xs <= house_rect[2]))[:, None]
    free &= ((ys >= house_rect[1]) & (ys <= house_rect[3]))[None, :]
    for c, h in zip(np.asarray(box_center, float), np.asarray(box_half, float)):
        if c[2] - h[2] >= agent_top or c[2] + h[2] <= 0.0:
            continue
        lo, hi = c[:2] - h[:2] - radius, c[:2] + h[:2] + radius
        i0, i1 = np.searchsorted(xs, lo[0]), np.searchsorted(xs, hi[0], side="right")
        j0, j1 = np.searchsorted(ys, lo[1]), np.searchsorted(ys, hi[1], side="right")
        if i0 >= i1 or j0 >= j1:
            continue
        dx = np.maximum(np.abs(xs[i0:i1] - c[0]) - h[0], 0.0)[:, None]
        dy = np.maximum(np.abs(ys[j0:j1] - c[1]) - h[1], 0.0)[None, :]
        free[i0:i1, j0:j1] &= dx * dx + dy * dy > radius * radius
    return free


def n_components(free) -> int:
    """Number of 4-connected components of the free cells."""
    _, n = scipy.ndimage.label(np.asarray(free), structure=[[0, 1, 0], [1, 1, 1], [0, 1, 0]])
    return int(n)


@flax.struct.dataclass
class DistanceField:
    """Geodesic distance (m) from every grid cell centre to one target; inf where unreachable."""

    dist: jax.Array  # (G, G) float32
    origin: jax.Array  # (2,)
    cell_size: jax.Array  # ()
    target: jax.Array  # (2,)


def cell_of(xy, origin, cell_size):
    return jnp.floor((jnp.asarray(xy) - origin) / cell_size).astype(jnp.int32)


def cell_center(ij, origin, cell_size):
    return origin + (jnp.asarray(ij, jnp.float32) + 0.5) * cell_size


def _shift(a, di, dj, fill):
    """b[i, j] = a[i + di, j + dj] (fill outside the grid)."""
    a = jnp.pad(a, 1, constant_values=fill)
    n, m = a.shape
    return jax.lax.dynamic_slice(a, (1 + di, 1 + dj), (n - 2, m - 2))


def seed_distances(free, origin, cell_size, target_xy):
    """Initial distances: free cells of the 3x3 block around the target hold their straight-line distance."""
    free = jnp.asarray(free)
    ij = cell_of(target_xy, origin, cell_size)
    ii = jnp.arange(free.shape[0])[:, None]
    jj = jnp.arange(free.shape[1])[None, :]
    near = (jnp.abs(ii - ij[0]) <= 1) & (jnp.abs(jj - ij[1]) <= 1) & free
    cx = origin[0] + (ii + 0.5) * cell_size
    cy = origin[1] + (jj + 0.5) * cell_size
    d = jnp.sqrt((cx - target_xy[0]) ** 2 + (cy - target_xy[1]) ** 2)
    return jnp.where(near, d, jnp.inf).astype(jnp.float32)


def distance_field(free, origin, cell_size, target_xy, sweeps_per_check: int = 8) -> DistanceField:
    """Shortest 8-connected path length (no corner cutting) from each free cell to the target.

    Bellman-Ford relaxation on the grid until nothing changes; pure JAX, so it
    runs inside jit and vmaps over houses and targets.
    """
    free = jnp.asarray(free, bool)
    origin = jnp.asarray(origin, jnp.float32)
    cell_size = jnp.asarray(cell_size, jnp.float32)
    target_xy = jnp.asarray(target_xy, jnp.float32)
    d0 = seed_distances(free, origin, cell_size, target_xy)
    return DistanceField(relax_distances(free, d0, cell_size, sweeps_per_check), origin, cell_size, target_xy)


def relax_distances(free, d0, cell_size, sweeps_per_check: int = 8) -> jax.Array:
    """min over seeds s of d0[s] + the shortest 8-connected path (no corner cutting) from each free
    cell to s: Bellman-Ford from the initial distances `d0` (G, G) (inf off the seeds) until nothing
    changes. `distance_field` seeds it at one target; a caller may seed many cells, each with its
    own offset (a multi-goal field)."""
    free = jnp.asarray(free, bool)
    cell_size = jnp.asarray(cell_size, jnp.float32)
    # a move from (i, j) to (i + di, j + dj) is allowed if both cells are free and,
    # for a diagonal, both cells it passes by are free too
    allowed = []
    for di, dj, w in MOVES:
        ok = free & _shift(free, di, dj, False)
        if di and dj:
            ok = ok & _shift(free, di, 0, False) & _shift(free, 0, dj, False)
        allowed.append((di, dj, w * cell_size, ok))

    def relax(d):
        best = d
        for di, dj, w, ok in allowed:
            best = jnp.minimum(best, jnp.where(ok, _shift(d, di, dj, jnp.inf) + w, jnp.inf))
        return best

    def body(carry):
        d, _ = carry
        new = jax.lax.fori_loop(0, sweeps_per_check, lambda _, x: relax(x), d)
        return new, jnp.any(new != d)

    d, _ = jax.lax.while_loop(lambda c: c[1], body, (jnp.asarray(d0, jnp.float32), jnp.array(True)))
    return d


def geodesic_distance(df: DistanceField, xy) -> jax.Array:
    """Geodesic distance (m) from a continuous point to the field's target.

    The minimum, over the 3x3 cells around the point, of the cell's distance
    plus the straight line to it; the straight line to the target itself when
    the point is within a cell of it. inf if no nearby cell reaches the target.
    """
    xy = jnp.asarray(xy, jnp.float32)
    ij = cell_of(xy, df.origin, df.cell_size)
    offs = jnp.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)], jnp.int32)
    cells = ij[None, :] + offs
    n, m = df.dist.shape
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < n) & (cells[:, 1] >= 0) & (cells[:, 1] < m)
    vals = df.dist[jnp.clip(cells[:, 0], 0, n - 1), jnp.clip(cells[:, 1], 0, m - 1)]
    centers = cell_center(cells, df.origin, df.cell_size)
    via = jnp.where(inside, vals + jnp.linalg.norm(centers - xy, axis=-1), jnp.inf)
    direct = jnp.linalg.norm(xy - df.target)
    direct = jnp.where(jnp.max(jnp.abs(xy - df.target)) <= df.cell_size, direct, jnp.inf)
    return jnp.minimum(jnp.min(via), direct)
