"""The minimum-action expert: shortest paths in number of actions over the env's own action lattice.

    clear = clearance_field(scene)                                    # once per house
    plan = plan_path(scene, clear, start_pose, target_pose, physics, max_actions)
    plan.actions                                                      # (max_actions,) moves, stop, then -1
    plans = plan_paths(scene, clear, starts, targets, physics, max_actions)  # a batch of pairs (B, 3)
    a = plan_action(plan.actions, t)                                  # its action at step t (stop past its end)

The lattice is the env's: a node is an exact pose (x, y, yaw) reached from the
start by forward 0.25 m / turn +-9 degree actions. `plan_path` runs a forward
breadth-first search from the *real* start pose: every stored pose is the exact
result of its action sequence (turns change only yaw, a forward adds 0.25 m along
the heading), so the path replays as planned wherever the physics meets no
obstacle. Poses are de-duplicated in bins (navigation-grid cell x 40 yaw bins of
9 degrees): the first pose to reach a bin is kept, later ones are dropped, which
keeps the search a finite BFS (one `lax.while_loop` step per action of depth) and
its frontier at most `frontier` poses. Among poses reaching a bin in the same
layer the one whose path switched fewest times between forwards and turns wins
(so paths turn in one go and walk straight runs), then the one made by a
forward, then the one from the earlier frontier slot.

A forward is allowed when the point it ends at and its midpoint lie in free grid
cells and keep `clearance` metres from every box footprint (the clearance field
read bilinearly; by default the collision sphere's radius, so that the physics
carries out the planned move exactly), or only the body's radius within END_ZONE
of the start or the target (tight starts and viewpoints are left and reached;
the collision skin may touch there and move the agent by a few cm). The goal: a pose within `goal_radius` of the target position
whose yaw bin is the target's (any yaw with `any_heading`); the path ends there
with stop. Pure JAX with static shapes: it jits and vmaps over targets. `plan_paths` runs a
batch's searches layer by layer on one shared pool of frontier poses (bitwise the same plans,
at about the cost of their live frontiers).
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from mindjax.scenes.arrays import SceneArrays
from mindjax.scenes.config import AGENT_TOP
from mindjax.scenes.navigation import cell_of, geodesic_distance
from mindjax.actions import FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from mindjax.sim.physics import PhysicsConfig

GOAL_RADIUS = 0.1  # m from the target position where the expert may stop
END_ZONE = 0.5  # m around the start and the target where a forward needs only the body's radius
FRONTIER = 8192  # poses per BFS layer (the static frontier size; overflow is reported)


@flax.struct.dataclass
class Plan:
    actions: jax.Array  # (L,) int32: the moves, then STOP, then -1 (all -1 when not found)
    n_actions: jax.Array  # () int32: moves + the stop (0 when not found)
    found: jax.Array  # () bool: a path to the goal within L - 1 moves exists on the lattice
    overflow: jax.Array  # () bool: some layer had more than `frontier` new poses (then it may not be minimal)
    frontier_peak: jax.Array  # () int32: the most new poses of one layer
    end_pose: jax.Array  # (3,) the planned pose where it stops (exact lattice arithmetic)


def clearance_field(scene: SceneArrays) -> jax.Array:
    """(G, G) distance (m) from each grid cell centre to the nearest footprint of a box that
    reaches into the agent's height range [0, AGENT_TOP) (1000 m when none does)."""
    n, m = scene.free.shape[-2:]
    c = scene.grid_origin + (jnp.stack(jnp.meshgrid(jnp.arange(n), jnp.arange(m), indexing="ij"), -1) + 0.5) \
        * scene.cell_size
    bc, bh = scene.box_center, scene.box_half
    reaches = scene.box_mask & (bc[:, 2] - bh[:, 2] < AGENT_TOP) & (bc[:, 2] + bh[:, 2] > 0.0)
    gap = jnp.maximum(jnp.abs(c[:, :, None, :] - bc[None, None, :, :2]) - bh[None, None, :, :2], 0.0)
    d = jnp.linalg.norm(gap, axis=-1)
    # finite where no box reaches (the bilinear read multiplies by zero weights)
    return jnp.min(jnp.where(reaches[None, None], d, 1e3), axis=-1).astype(jnp.float32)


def _bilinear_cell(shape, origin, cell, xy):
    """The lower corner (i, j) of the 2 x 2 block of a (n, m) field's cells around points xy
    (..., 2) and the fractions (fx, fy) of the way across it: a bilinear read's indices and weights."""
    n, m = shape
    u = (xy - origin) / cell - 0.5
    i0 = jnp.floor(u).astype(jnp.int32)
    f = u - i0
    i = jnp.clip(i0[..., 0], 0, n - 2)
    j = jnp.clip(i0[..., 1], 0, m - 2)
    return i, j, jnp.clip(f[..., 0], 0, 1), jnp.clip(f[..., 1], 0, 1)


def _clearance_at(clear, origin, cell, xy):
    """Bilinear read of the clearance field at points xy (..., 2)."""
    i, j, fx, fy = _bilinear_cell(clear.shape, origin, cell, xy)
    return ((1 - fx) * (1 - fy) * clear[i, j] + fx * (1 - fy) * clear[i + 1, j]
            + (1 - fx) * fy * clear[i, j + 1] + fx * fy * clear[i + 1, j + 1])


def _clearance_quads(clear):
    """(G - 1, G - 1, 4): each cell's 2 x 2 block of the clearance field, in `_clearance_at`'s order."""
    return jnp.stack([clear[:-1, :-1], clear[1:, :-1], clear[:-1, 1:], clear[1:, 1:]], -1)


def _clearance_at_quads(quads, origin, cell, xy):
    """`_clearance_at` from `_clearance_quads(clear)`: the same arithmetic on the same four values,
    read by one gather (a quarter of the index arithmetic; the searches read it twice a pose)."""
    i, j, fx, fy = _bilinear_cell((quads.shape[0] + 1, quads.shape[1] + 1), origin, cell, xy)
    q = quads[i, j]
    return ((1 - fx) * (1 - fy) * q[..., 0] + fx * (1 - fy) * q[..., 1]
            + (1 - fx) * fy * q[..., 2] + fx * fy * q[..., 3])


def _free_at(free, origin, cell, xy):
    ij = cell_of(xy, origin, cell)
    n, m = free.shape
    inside = (ij[..., 0] >= 0) & (ij[..., 0] < n) & (ij[..., 1] >= 0) & (ij[..., 1] < m)
    return inside & free[jnp.clip(ij[..., 0], 0, n - 1), jnp.clip(ij[..., 1], 0, m - 1)]


def plan_path(scene: SceneArrays, clear, start_pose, target_pose, physics: PhysicsConfig = PhysicsConfig(),
              max_actions: int = 200, clearance: float | None = None, goal_radius: float = GOAL_RADIUS,
              any_heading: bool = False, frontier: int = FRONTIER) -> Plan:
    """The minimum-action path from `start_pose` to `target_pose` (see the module docstring).

    clear: `clearance_field(scene)`; clearance: metres a forward keeps from the boxes (default the
    agent's collision radius, agent_radius + contact_skin); max_actions: the budget, stop included.
    """
    init, layer, finish = _search(scene, clear, physics, max_actions, clearance, goal_radius, any_heading, frontier)
    return finish(jax.lax.while_loop(lambda c: ~c["done"], layer, init(start_pose, target_pose)))


def plan_paths(scene: SceneArrays, clear, start_poses, target_poses, physics: PhysicsConfig = PhysicsConfig(),
               max_actions: int = 200, clearance: float | None = None, goal_radius: float = GOAL_RADIUS,
               any_heading: bool = False, frontier: int = FRONTIER, active=None) -> Plan:
    """`plan_path` for a batch of (start, target) pairs (B, 3) in one house: the same plans, with a
    leading batch axis. `active` (B,) bool, optional: the pairs to search (the others come back not
    found, with no work spent on them).

    The searches advance together, one layer of all of them per loop step, and share one pool of
    frontier poses: each search's poses lie in one contiguous block of the pool, in its own order,
    and a search leaves the pool when it is done. Each layer expands only a prefix of the pool that
    holds all its poses (the smallest of a ladder of static sizes), so a layer costs about the
    batch's live frontier, not B x `frontier`: frontiers are mostly far below `frontier`, finished
    searches wait for the longest, and most layers of a batch expand a few hundred to a few
    thousand poses per search. Candidates keep the index a single search gives them (action group
    x `frontier` + the pose's slot in its search's frontier), so every bid, win and kept pose is
    the one `plan_path` finds, and the plans are bitwise its plans."""
    return plan_paths_in(None, scene, clear, start_poses, target_poses, physics, max_actions, clearance, goal_radius,
                         any_heading, frontier, active)[0]


def plan_paths_in(table, scene: SceneArrays, clear, start_poses, target_poses,
                  physics: PhysicsConfig = PhysicsConfig(), max_actions: int = 200, clearance: float | None = None,
                  goal_radius: float = GOAL_RADIUS, any_heading: bool = False, frontier: int = FRONTIER,
                  active=None) -> tuple[Plan, jax.Array]:
    """`plan_paths` on a caller's table: `table` (B * G * G * K,) int32, its contents ignored (None:
    a fresh one); returns (the plans, the table). A caller that searches batch after batch passes
    the last call's table back in, donated (`jax.jit(..., donate_argnums=...)`): filling a table
    whose memory the process holds already costs a fraction of mapping a fresh one (131 MB for 32
    pairs on the 160 x 160 grid)."""
    init, layer, finish, sizes = _pooled_search(
        scene, clear, jnp.asarray(start_poses, jnp.float32), jnp.asarray(target_poses, jnp.float32), physics,
        max_actions, clearance, goal_radius, any_heading, frontier, active, table)

    # a loop per prefix size, each running the layers whose pool that size fits best, in one outer
    # loop that starts again from the smallest size when the pool shrinks (while loops update
    # their carry in place; a lax.switch between the sizes would copy the table every layer)
    def body(c):
        for lo, P in zip((0,) + sizes[:-1], sizes):
            c = jax.lax.while_loop(
                lambda c, lo=lo, P=P: ~jnp.all(c["done"]) & (jnp.sum(c["cnt"]) > lo) & (jnp.sum(c["cnt"]) <= P),
                lambda c, P=P: layer(P, c), c)
        return c

    c = jax.lax.while_loop(lambda c: ~jnp.all(c["done"]), body, init)
    return finish(c), c["table"]


def plan_action(actions, step) -> jax.Array:
    """The action an expert path takes at step `step`: its replay, one step at a time. actions
    (..., L) are laid out as `Plan.actions` (the moves, stop, then -1), step (...) int; stop once
    the path has ended (and at once when it is all -1: no path was found)."""
    L = actions.shape[-1]
    a = jnp.take_along_axis(actions, jnp.clip(step, 0, L - 1)[..., None], axis=-1)[..., 0]
    return jnp.where((step < L) & (a >= 0), a, STOP).astype(jnp.int32)


def _search(scene, clear, physics, max_actions, clearance, goal_radius, any_heading, frontier):
    """The breadth-first search of one (start, target) pair in parts: `init(start, target)` -> carry,
    `layer(carry)` -> the carry one action deeper (unchanged once done), `finish(carry)` -> Plan."""
    L, F = int(max_actions), int(frontier)
    if L < 1 or F < 1:
        raise ValueError(f"plan_path: max_actions ({max_actions}) and frontier ({frontier}) must be positive")
    if (L + 1) * 128 * 3 * F >= 2 ** 31:  # the layer's bids (see body) are int32
        raise ValueError(f"plan_path: max_actions={L} x frontier={F} too large (need (L + 1) * 384 * F < 2**31)")
    K = int(round(360.0 / physics.turn_deg))
    if abs(K * physics.turn_deg - 360.0) > 1e-6:
        raise ValueError(f"plan_path: turn_deg={physics.turn_deg} must divide 360 degrees")
    need = jnp.float32(physics.agent_radius + physics.contact_skin if clearance is None else clearance)
    free = jnp.asarray(scene.free, bool)
    G0, G1 = free.shape
    N = G0 * G1 * K
    origin, cell = jnp.asarray(scene.grid_origin, jnp.float32), jnp.asarray(scene.cell_size, jnp.float32)
    step, turn = jnp.float32(physics.forward_m), jnp.float32(np.deg2rad(physics.turn_deg))

    def node_of(xy, k):
        ij = jnp.clip(cell_of(xy, origin, cell), 0, jnp.array([G0 - 1, G1 - 1]))
        return (ij[..., 0] * G1 + ij[..., 1]) * K + k

    def at_goal(xy, k, target):
        near = jnp.linalg.norm(xy - target[:2], axis=-1) <= goal_radius
        k_target = jnp.mod(jnp.round(target[2] / turn).astype(jnp.int32), K)
        return near if any_heading else near & (k == k_target)

    loose = jnp.float32(physics.agent_radius)

    def need_at(xy, start, target):
        """The clearance a forward must keep at xy: `need`, but only the body's radius (the grid's own
        margin) within END_ZONE of the start or the target, so that tight starts and viewpoints are
        left and reached (there the collision skin may touch, moving the agent by a few cm)."""
        ends = (jnp.linalg.norm(xy - start[:2], axis=-1) <= END_ZONE) | \
               (jnp.linalg.norm(xy - target[:2], axis=-1) <= END_ZONE)
        return jnp.where(ends, loose, need)

    C = 3 * F
    S = 128  # switch counts are compared up to this
    act = jnp.repeat(jnp.array([FORWARD, TURN_LEFT, TURN_RIGHT], jnp.int32), F)

    def init(start, target):
        start, target = jnp.asarray(start, jnp.float32), jnp.asarray(target, jnp.float32)
        k0 = jnp.mod(jnp.round(start[2] / turn).astype(jnp.int32), K)
        n0 = node_of(start[:2], k0)
        # table[node]: -1 unseen; else the code of the move that first reached the bin, parent node * 4 + action
        # (the start: N * 4); while a layer is resolved, the bidding candidates' values d * C + (C - 1 - index)
        table = jnp.full((N,), -1, jnp.int32).at[n0].set(N * 4)
        fr = dict(xy=jnp.zeros((F, 2), jnp.float32).at[0].set(start[:2]),
                  yaw=jnp.zeros((F,), jnp.float32).at[0].set(start[2]),
                  k=jnp.zeros((F,), jnp.int32).at[0].set(k0), node=jnp.zeros((F,), jnp.int32).at[0].set(n0),
                  valid=jnp.zeros((F,), bool).at[0].set(True),
                  # switches between forward and turning so far (capped), and whether the last move was a forward
                  switches=jnp.zeros((F,), jnp.int32), fwd=jnp.zeros((F,), bool))
        found0 = at_goal(start[:2], k0, target)
        return dict(d=jnp.int32(0), fr=fr, table=table, found=found0, goal_node=n0, done=found0, peak=jnp.int32(1),
                    end=start, start=start, target=target)

    def layer(c):
        fr, table, start, target = c["fr"], c["table"], c["start"], c["target"]
        live = ~c["done"]  # a finished search (in a batch that goes on) writes nothing and keeps its carry
        d = c["d"] + 1
        head = jnp.stack([jnp.cos(fr["yaw"]), jnp.sin(fr["yaw"])], -1)
        ahead, mid = fr["xy"] + step * head, fr["xy"] + 0.5 * step * head
        fwd_ok = (fr["valid"] & _free_at(free, origin, cell, ahead) & _free_at(free, origin, cell, mid)
                  & (_clearance_at(clear, origin, cell, ahead) >= need_at(ahead, start, target))
                  & (_clearance_at(clear, origin, cell, mid) >= need_at(mid, start, target)))
        xy = jnp.concatenate([ahead, fr["xy"], fr["xy"]])
        yaw = jnp.concatenate([fr["yaw"], fr["yaw"] + turn, fr["yaw"] - turn])
        kl, kr = jnp.mod(fr["k"] + 1, K), jnp.mod(fr["k"] - 1, K)
        k = jnp.concatenate([fr["k"], kl, kr])
        base = fr["node"] - fr["k"]
        node = jnp.concatenate([node_of(ahead, fr["k"]), base + kl, base + kr])
        ok = live & jnp.concatenate([fwd_ok, fr["valid"], fr["valid"]]) & (table[node] < 0)
        is_fwd = act == FORWARD
        first = d == 1
        switches = jnp.tile(fr["switches"], 3) + (~first & (jnp.tile(fr["fwd"], 3) != is_fwd))
        # of the candidates for one unseen bin, the one with the fewest switches between forward and
        # turning wins (straight runs), then the lowest index (forwards come first)
        value = (d * S + (S - 1 - jnp.minimum(switches, S - 1))) * C + (C - 1 - jnp.arange(C, dtype=jnp.int32))
        table = table.at[jnp.where(ok, node, N)].max(value, mode="drop")
        win = ok & (table[node] == value)
        table = table.at[jnp.where(win, node, N)].set(jnp.tile(fr["node"], 3) * 4 + act, mode="drop")
        goal = win & at_goal(xy, k, target)
        g = jnp.argmax(goal)
        count = jnp.sum(win)
        (idx,) = jnp.nonzero(win, size=F, fill_value=0)
        nfr = dict(xy=xy[idx], yaw=yaw[idx], k=k[idx], node=node[idx], valid=jnp.arange(F) < count,
                   switches=switches[idx], fwd=is_fwd[idx])
        found = jnp.any(goal)
        new = dict(d=d, fr=nfr, found=found, goal_node=node[g], done=found | (count == 0) | (d >= L - 1),
                   peak=jnp.maximum(c["peak"], count), end=jnp.concatenate([xy[g], yaw[g][None]]))
        keep = jax.tree.map(lambda n, o: jnp.where(live, n, o), new, {f: c[f] for f in new})
        return dict(c, table=table, **keep)

    def finish(c):
        d, table, found = c["d"], c["table"], c["found"]

        def back(i, bc):
            node, acts = bc
            code = table[node]
            on = i < d
            acts = acts.at[jnp.where(on, d - 1 - i, L)].set(code % 4, mode="drop")
            return jnp.where(on, code // 4, node), acts

        _, acts = jax.lax.fori_loop(0, L, back, (c["goal_node"], jnp.full((L,), -1, jnp.int32)))
        acts = acts.at[d].set(STOP, mode="drop")
        acts = jnp.where(found, acts, -1)
        return Plan(actions=acts, n_actions=jnp.where(found, d + 1, 0).astype(jnp.int32), found=found,
                    overflow=c["peak"] > F, frontier_peak=c["peak"], end_pose=jnp.where(found, c["end"], c["start"]))

    return init, layer, finish


def corrective_action(free, df, target_yaw, pose, physics: PhysicsConfig = PhysicsConfig(),
                      settle: float = 0.05, straight: float = 0.03) -> jax.Array:
    """The action a walker heading along the geodesic takes at an arbitrary `pose` (3,): the label
    DAgger (`mindjax.train.dagger`) gives the states a learner's own rollout reaches, off the
    expert's paths. One forward looked ahead on the target's geodesic distance field `df`
    (`mindjax.scenes.navigation.DistanceField`) over the free grid `free` (G, G), from each of the
    K = 360 / turn_deg headings the agent can reach by turning on the spot:

    - walking: forward when the current heading's forward gains at most `straight` m less
      geodesic distance than the best heading's (so runs go straight while they point roughly the
      right way), else a turn towards the best heading, the shorter way (a tie: left). A forward
      whose end point or midpoint lies in a blocked cell is no candidate.
    - arrived (no forward brings the agent `settle` m closer): turn to the viewpoint's heading
      `target_yaw` the shorter way, and stop once within half a turn of it.

    Pure JAX; vmap it over poses and episodes."""
    K = int(round(360.0 / physics.turn_deg))
    step, turn = jnp.float32(physics.forward_m), jnp.float32(np.deg2rad(physics.turn_deg))
    pose = jnp.asarray(pose, jnp.float32)
    xy, yaw = pose[:2], pose[2]
    here = geodesic_distance(df, xy)
    k = jnp.arange(K)
    unit = jnp.stack([jnp.cos(yaw + turn * k), jnp.sin(yaw + turn * k)], -1)
    ends, mids = xy + step * unit, xy + 0.5 * step * unit
    ok = _free_at(free, df.origin, df.cell_size, ends) & _free_at(free, df.origin, df.cell_size, mids)
    gain = jnp.where(ok, here - jax.vmap(lambda p: geodesic_distance(df, p))(ends), -jnp.inf)
    best = jnp.argmax(gain)  # the first of equals: the current heading, then the left turns
    arrived = ~(gain[best] >= settle)
    walk = jnp.where(gain[0] >= gain[best] - straight, FORWARD, jnp.where(best <= K // 2, TURN_LEFT, TURN_RIGHT))
    dyaw = jnp.arctan2(jnp.sin(target_yaw - yaw), jnp.cos(target_yaw - yaw))
    settle_turn = jnp.where(jnp.abs(dyaw) <= 0.5 * turn, STOP, jnp.where(dyaw > 0, TURN_LEFT, TURN_RIGHT))
    return jnp.where(arrived, settle_turn, walk).astype(jnp.int32)


def _pool_sizes(capacity: int, smallest: int = 1024, fine_from: int = 8192) -> tuple[int, ...]:
    """The static prefix sizes a pooled layer may expand: powers of two from `smallest`, from
    `fine_from` on with 1.5 x each between them (the large layers take most of a search's time, and
    a layer's cost follows its prefix size), then the pool's capacity. Each size is one loop to
    compile (about 2 s each on two cores)."""
    sizes, p = [], min(smallest, capacity)
    while p < capacity:
        sizes.append(p)
        if p >= fine_from and p * 3 // 2 < capacity:
            sizes.append(p * 3 // 2)
        p *= 2
    return tuple(sizes) + (capacity,)


def _pooled_search(scene, clear, starts, targets, physics, max_actions, clearance, goal_radius, any_heading, frontier,
                   active, table=None):
    """`plan_paths`' search (its docstring) in parts, as `_search`'s for B pairs on one pool: the
    carry `init`, `layer(P, carry)` one action deeper (expanding the pool's first P poses, P >= their
    number), `finish(carry)` -> Plan, and the ladder of sizes P."""
    L, F = int(max_actions), int(frontier)
    B = starts.shape[0]
    if L < 1 or F < 1:
        raise ValueError(f"plan_path: max_actions ({max_actions}) and frontier ({frontier}) must be positive")
    if (L + 1) * 128 * 3 * F >= 2 ** 31:  # the layer's bids are int32
        raise ValueError(f"plan_path: max_actions={L} x frontier={F} too large (need (L + 1) * 384 * F < 2**31)")
    K = int(round(360.0 / physics.turn_deg))
    if abs(K * physics.turn_deg - 360.0) > 1e-6:
        raise ValueError(f"plan_path: turn_deg={physics.turn_deg} must divide 360 degrees")
    need = jnp.float32(physics.agent_radius + physics.contact_skin if clearance is None else clearance)
    loose = jnp.float32(physics.agent_radius)
    free = jnp.asarray(scene.free, bool)
    G0, G1 = free.shape
    N = G0 * G1 * K
    if B * N >= 2 ** 31:
        raise ValueError(f"plan_paths: {B} pairs x {N} lattice bins exceed an int32 table index")
    origin, cell = jnp.asarray(scene.grid_origin, jnp.float32), jnp.asarray(scene.cell_size, jnp.float32)
    quads = _clearance_quads(jnp.asarray(clear))
    step, turn = jnp.float32(physics.forward_m), jnp.float32(np.deg2rad(physics.turn_deg))
    C, S, M = 3 * F, 128, B * F  # a search's candidates, switch counts compared up to S, the pool's capacity
    active = jnp.ones((B,), bool) if active is None else jnp.asarray(active, bool)

    def node_of(xy, k):
        ij = jnp.clip(cell_of(xy, origin, cell), 0, jnp.array([G0 - 1, G1 - 1]))
        return (ij[..., 0] * G1 + ij[..., 1]) * K + k

    def near_goal(xy, target):
        return jnp.linalg.norm(xy - target[..., :2], axis=-1) <= goal_radius

    def at_goal(near, k, target):
        k_target = jnp.mod(jnp.round(target[..., 2] / turn).astype(jnp.int32), K)
        return near if any_heading else near & (k == k_target)

    def need_at(xy, start, target):
        ends = (jnp.linalg.norm(xy - start[..., :2], axis=-1) <= END_ZONE) | \
               (jnp.linalg.norm(xy - target[..., :2], axis=-1) <= END_ZONE)
        return jnp.where(ends, loose, need)

    k0 = jnp.mod(jnp.round(starts[:, 2] / turn).astype(jnp.int32), K)
    n0 = node_of(starts[:, :2], k0)
    near0 = near_goal(starts[:, :2], targets)
    found0 = active & at_goal(near0, k0, targets)
    done0 = ~active | found0
    cnt0 = (~done0).astype(jnp.int32)
    off0 = jnp.cumsum(cnt0) - cnt0
    slot0 = jnp.where(done0, M, off0)  # each searching pair's start pose at the head of its block
    b_all = jnp.arange(B, dtype=jnp.int32)
    # table[b * N + node]: as plan_path's table of pair b (codes parent node * 4 + action, local to the pair)
    if table is None:
        table = jnp.full((B * N,), -1, jnp.int32)
    else:
        if table.shape != (B * N,) or table.dtype != jnp.int32:
            raise ValueError(f"plan_paths_in: table must be ({B * N},) int32 (got {table.shape} {table.dtype})")
        table = table | -1  # all -1, in the caller's buffer (an op on it, so that its donation is used)
    table = table.at[b_all * N + n0].set(N * 4)
    fr = dict(xy=jnp.zeros((M, 2), jnp.float32).at[slot0].set(starts[:, :2], mode="drop"),
              yaw=jnp.zeros((M,), jnp.float32).at[slot0].set(starts[:, 2], mode="drop"),
              k=jnp.zeros((M,), jnp.int32).at[slot0].set(k0, mode="drop"),
              node=jnp.zeros((M,), jnp.int32).at[slot0].set(n0, mode="drop"),
              sid=jnp.zeros((M,), jnp.int32).at[slot0].set(b_all, mode="drop"),
              near=jnp.zeros((M,), bool).at[slot0].set(near0, mode="drop"),
              switches=jnp.zeros((M,), jnp.int32), fwd=jnp.zeros((M,), bool))
    init = dict(layer=jnp.int32(0), table=table, fr=fr, off=off0, cnt=cnt0,
                d=jnp.zeros((B,), jnp.int32), found=found0, goal_node=n0, done=done0,
                peak=jnp.ones((B,), jnp.int32), end=starts)

    def layer(P, c):
        """One layer of every searching pair, expanding the pool's first P poses (P >= their number)."""
        Q = min(3 * P, M)
        fr, table, off, cnt, done = c["fr"], c["table"], c["off"], c["cnt"], c["done"]
        d = c["layer"] + 1
        total = jnp.sum(cnt)
        p = jnp.arange(P, dtype=jnp.int32)
        valid = p < total
        b = jnp.clip(fr["sid"][:P], 0, B - 1)
        slot = p - off[b]  # the pose's slot in its own search's frontier
        xy0, yaw0, kk, node0 = fr["xy"][:P], fr["yaw"][:P], fr["k"][:P], fr["node"][:P]
        start, target = starts[b], targets[b]
        head = jnp.stack([jnp.cos(yaw0), jnp.sin(yaw0)], -1)
        ahead, mid = xy0 + step * head, xy0 + 0.5 * step * head
        fwd_ok = (valid & _free_at(free, origin, cell, ahead) & _free_at(free, origin, cell, mid)
                  & (_clearance_at_quads(quads, origin, cell, ahead) >= need_at(ahead, start, target))
                  & (_clearance_at_quads(quads, origin, cell, mid) >= need_at(mid, start, target)))
        xy = jnp.concatenate([ahead, xy0, xy0])
        yaw = jnp.concatenate([yaw0, yaw0 + turn, yaw0 - turn])
        kl, kr = jnp.mod(kk + 1, K), jnp.mod(kk - 1, K)
        k = jnp.concatenate([kk, kl, kr])
        base = node0 - kk
        node = jnp.concatenate([node_of(ahead, kk), base + kl, base + kr])
        bc = jnp.tile(b, 3)
        gnode = bc * N + node
        ok = jnp.concatenate([fwd_ok, valid, valid]) & (table[gnode] < 0)
        group = jnp.repeat(jnp.arange(3, dtype=jnp.int32), P)
        is_fwd = group == 0
        act = jnp.array([FORWARD, TURN_LEFT, TURN_RIGHT], jnp.int32)[group]
        first = d == 1
        switches = jnp.tile(fr["switches"][:P], 3) + (~first & (jnp.tile(fr["fwd"][:P], 3) != is_fwd))
        index = group * F + jnp.tile(slot, 3)  # the candidate's index in its own search (plan_path's layer)
        value = (d * S + (S - 1 - jnp.minimum(switches, S - 1))) * C + (C - 1 - index)
        table = table.at[jnp.where(ok, gnode, B * N)].max(value, mode="drop")
        win = ok & (table[gnode] == value)
        table = table.at[jnp.where(win, gnode, B * N)].set(jnp.tile(node0, 3) * 4 + act, mode="drop")
        # a turn stays where its pose is: whether that is within the goal radius was found when the
        # pose was made (its flag in the pool), only a forward's end point is measured
        near = jnp.concatenate([near_goal(ahead, target), fr["near"][:P], fr["near"][:P]])
        goal = win & at_goal(near, k, jnp.tile(target, (3, 1)))
        # per search: its wins in each action group (its block of each group's P candidates is
        # [off, off + cnt)), their ranks in its own candidate order, its first goal
        w = win.reshape(3, P).astype(jnp.int32)
        # (3, P + 1); an associative scan runs in about half the time of cumsum's reduce-window on CPU
        pc = jnp.concatenate([jnp.zeros((3, 1), jnp.int32), jax.lax.associative_scan(jnp.add, w, axis=1)], axis=1)
        lo = jnp.minimum(off, P)
        wins = pc[:, jnp.minimum(off + cnt, P)] - pc[:, lo]  # (3, B)
        count = jnp.sum(wins, axis=0)
        before = jnp.cumsum(wins, axis=0) - wins  # wins of the search in the earlier groups
        rank = (pc[:, :P] - pc[:, lo][:, b] + before[:, b]).reshape(-1)
        g = jnp.full((B,), 3 * P, jnp.int32).at[jnp.where(goal, bc, B)].min(jnp.arange(3 * P, dtype=jnp.int32),
                                                                         mode="drop")
        found = g < 3 * P
        g = jnp.where(found, g, 0)
        live = ~done
        now_done = found | (count == 0) | (d >= L - 1)
        stay = live & ~now_done
        ncnt = jnp.where(stay, jnp.minimum(count, F), 0)
        noff = jnp.cumsum(ncnt) - ncnt
        keep = win & (rank < F) & stay[bc]
        src = jnp.zeros((Q,), jnp.int32).at[jnp.where(keep, noff[bc] + rank, Q)].set(
            jnp.arange(3 * P, dtype=jnp.int32), mode="drop")
        new_fr = dict(xy=xy[src], yaw=yaw[src], k=k[src], node=node[src], sid=bc[src], near=near[src],
                      switches=switches[src], fwd=is_fwd[src])
        fr = {f: fr[f].at[:Q].set(new_fr[f]) for f in fr}
        upd = lambda n, o: jnp.where(live.reshape((B,) + (1,) * (n.ndim - 1)), n, o)  # noqa: E731
        return dict(layer=d, table=table, fr=fr, off=noff, cnt=ncnt,
                    d=upd(jnp.full((B,), d), c["d"]), found=upd(found, c["found"]),
                    goal_node=upd(node[g], c["goal_node"]),
                    done=c["done"] | now_done, peak=upd(jnp.maximum(c["peak"], count), c["peak"]),
                    end=upd(jnp.concatenate([xy[g], yaw[g][:, None]], -1), c["end"]))

    def finish(c):
        d, table, found = c["d"], c["table"], c["found"]

        def back(i, bc):
            node, acts = bc
            code = table[b_all * N + node]
            on = i < d
            acts = acts.at[b_all, jnp.where(on, d - 1 - i, L)].set(code % 4, mode="drop")
            return jnp.where(on, code // 4, node), acts

        _, acts = jax.lax.fori_loop(0, L, back, (c["goal_node"], jnp.full((B, L), -1, jnp.int32)))
        acts = acts.at[b_all, d].set(STOP, mode="drop")
        acts = jnp.where(found[:, None], acts, -1)
        return Plan(actions=acts, n_actions=jnp.where(found, d + 1, 0).astype(jnp.int32), found=found,
                    overflow=c["peak"] > F, frontier_peak=c["peak"],
                    end_pose=jnp.where(found[:, None], c["end"], starts))

    return init, layer, finish, _pool_sizes(M)
