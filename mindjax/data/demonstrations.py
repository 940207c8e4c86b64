"""Target viewpoints and expert demonstrations, batched and jitted once per process.

    demo = Demonstrator(EnvConfig(...), max_actions=...)
    frac = demo.visibility(scene, poses, obj_a, obj_b)        # (C, 2) pixel fractions
    path = demo.demonstrate(scene, starts, targets)           # expert actions, physics poses, spawns

Viewpoints: free grid cells 0.4-2.5 m from the referent's footprint, headed
at it (yaw rounded to the 9-degree turn grid). Each candidate is rendered with
the env's camera; the fraction of pixels whose segmentation box belongs to an
object is read from `SceneArrays.box_object`.

Expert (`mindjax.sim.expert.plan_paths`, a batch at a time): per target, a breadth-first search over the env's
action lattice from the real start pose finds a minimum-action path to the viewpoint's position
(within 0.1 m) and heading (its 9-degree bin), ending with stop. The plan's actions are then
carried out by the env's physics (`EQAEnv.transition`, from the start pose) in a loop that
records the poses: the last is where the actions take the agent, what the dataset checks
(near the target, the target in view). A path not found within `max_actions` is marked not
stopped (and dropped by the dataset).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.data.spawns import spawn_index
from mindjax.scenes.navigation import distance_field, geodesic_distance
from mindjax.sim.camera import render
from mindjax.sim.env import EQAEnv, EnvConfig, Episode
from mindjax.sim.expert import clearance_field, plan_paths_in


class Demonstrator:
    """Jitted, batched viewpoint checks, expert rollouts and replays (one compile per shape)."""

    def __init__(self, env_config: EnvConfig, max_actions: int, render_batch: int = 256, episode_batch: int = 8,
                 search_batch: int = 32):
        self.env = EQAEnv(env_config)
        self.max_actions = int(max_actions)
        self.render_batch = int(render_batch)
        self.episode_batch = int(episode_batch)
        self.search_batch = int(search_batch)
        cam = env_config.camera
        physics = env_config.physics
        env, L = self.env, self.max_actions

        def fractions(scene, pose, a, b):
            seg = render(scene, pose, cam).segmentation
            obj = jnp.where(seg >= 0, scene.box_object[jnp.clip(seg, 0)], -1)
            n = seg.size
            return jnp.stack([jnp.sum(obj == a) / n, jnp.sum((obj == b) & (b >= 0)) / n])

        self._fractions = jax.jit(jax.vmap(fractions, in_axes=(None, 0, 0, 0)))

        def field(scene, target):
            return distance_field(scene.free, scene.grid_origin, scene.cell_size, target[:2]).dist

        def replay(scene, actions, n, start, target, dist, T):
            # the physics steps only as long as the batch's longest path (T): past its end a path's
            # state is kept as it is, so the poses recorded there are its final pose
            st = env.begin(scene, Episode(start, target[:2], dist), obs=None)

            def body(t, c):
                st, poses = c
                a = actions[t]
                nxt = env.transition(st, jnp.maximum(a, 0))
                return jax.tree_util.tree_map(lambda o, nw: jnp.where(a < 0, o, nw), st, nxt), poses.at[t].set(st.pose)

            final, poses = jax.lax.fori_loop(0, T, body, (st, jnp.zeros((L + 1, 3), jnp.float32)))
            poses = jnp.where((jnp.arange(L + 1) >= T)[:, None], final.pose, poses)
            idx = spawn_index(actions, n)
            spawn = poses[jnp.clip(idx, 0)]
            d0 = jax.vmap(lambda p: geodesic_distance(final.target, p[:2]))(spawn)
            d_start = geodesic_distance(final.target, start[:2])
            return poses, spawn, idx >= 0, d0, d_start

        def replays(scene, actions, n_actions, starts, targets, dist):
            return jax.vmap(replay, in_axes=(None, 0, 0, 0, 0, 0, None))(
                scene, actions, n_actions, starts, targets, dist, jnp.max(n_actions))

        def search(scene, clear, starts, targets, active, table):
            # plan_paths: the batch's searches on one pool of frontier poses, each layer costing
            # about their live frontier; in the table of the last call (donated)
            plan, table = plan_paths_in(table, scene, clear, starts, targets, physics, L, active=active)
            return (plan.actions, plan.n_actions, plan.found, plan.overflow), table

        self._search = jax.jit(search, donate_argnums=5)
        self._table = None
        self._replay = jax.jit(replays)
        self._fields = jax.jit(jax.vmap(field, in_axes=(None, 0)))
        self._clearance = jax.jit(clearance_field)
        self._house = (None, {})

    # -- batching helpers: pad every call to a fixed batch so each function compiles once --------

    @staticmethod
    def _chunks(n, size):
        return [(i, min(i + size, n)) for i in range(0, n, size)]

    @staticmethod
    def _pad(x, size):
        x = np.asarray(x)
        if len(x) == size:
            return x
        return np.concatenate([x, np.repeat(x[-1:], size - len(x), axis=0)])

    def visibility(self, scene, poses, obj_a, obj_b) -> np.ndarray:
        """(C, 2) fraction of pixels showing object obj_a[i] and obj_b[i] (0 where obj_b < 0)."""
        poses = np.asarray(poses, np.float32)
        out = np.zeros((len(poses), 2), np.float32)
        B = self.render_batch
        for i, j in self._chunks(len(poses), B):
            r = self._fractions(scene, self._pad(poses[i:j], B), self._pad(np.asarray(obj_a[i:j], np.int32), B),
                                self._pad(np.asarray(obj_b[i:j], np.int32), B))
            out[i:j] = np.asarray(r)[: j - i]
        return out

    def _of_house(self, scene) -> dict:
        """What is solved once per house (the last scene asked about): its clearance field, and the
        distance fields of its targets."""
        if self._house[0] is not scene:
            self._house = (scene, {"fields": {}})
        return self._house[1]

    def clearance(self, scene):
        memo = self._of_house(scene)
        if "clear" not in memo:
            memo["clear"] = self._clearance(scene)
        return memo["clear"]

    def target_fields(self, scene, targets) -> np.ndarray:
        """(N, G, G) geodesic distance fields to targets[:, :2], each solved once per house: a
        house's recovery demonstrations go to its questions' viewpoints, and questions about the
        same objects share one."""
        cache = self._of_house(scene)["fields"]
        keys = [p.tobytes() for p in np.asarray(targets, np.float32)[:, :2]]
        new = list(dict.fromkeys(k for k in keys if k not in cache))
        if new:
            todo = np.stack([np.frombuffer(k, np.float32) for k in new])
            B = self.episode_batch
            for i, j in self._chunks(len(todo), B):
                got = np.asarray(self._fields(scene, self._pad(todo[i:j], B)))
                cache.update(zip(new[i:j], got[: j - i]))
        return np.stack([cache[k] for k in keys])

    def demonstrate(self, scene, starts, targets) -> dict:
        """Expert paths from starts (N, 3) to target viewpoints (N, 3): searched `search_batch` pairs
        a call (padded with pairs not searched), replayed `episode_batch` a call (padded with
        copies of the last). Pairs go in order of straight-line distance (the order changes no path)."""
        starts, targets = np.asarray(starts, np.float32), np.asarray(targets, np.float32)
        n = len(starts)
        order = np.argsort(np.linalg.norm(starts[:, :2] - targets[:, :2], axis=1), kind="stable")
        starts, targets = starts[order], targets[order]
        S = self.search_batch
        clear = self.clearance(scene)
        G0, G1 = np.shape(scene.free)[-2:]
        size = S * G0 * G1 * round(360.0 / self.env.config.physics.turn_deg)
        if self._table is None or self._table.shape != (size,):
            self._table = jnp.zeros((size,), jnp.int32)
        plan = []
        for i, j in self._chunks(n, S):
            r, self._table = self._search(scene, clear, self._pad(starts[i:j], S), self._pad(targets[i:j], S),
                                          np.arange(S) < j - i, self._table)
            plan.append([np.asarray(x)[: j - i] for x in r])
        actions, n_actions, found, overflow = (np.concatenate(x) for x in zip(*plan))
        dist = self.target_fields(scene, targets)
        B = self.episode_batch
        parts = []
        for i, j in self._chunks(n, B):
            r = self._replay(scene, self._pad(actions[i:j], B), self._pad(n_actions[i:j], B),
                             self._pad(starts[i:j], B), self._pad(targets[i:j], B), self._pad(dist[i:j], B))
            parts.append([np.asarray(x)[: j - i] for x in r])
        poses, spawn, valid, d0, d_start = (np.concatenate(x) for x in zip(*parts))
        back = np.argsort(order)
        out = {"actions": actions, "poses": poses, "n_actions": n_actions, "stopped": found, "spawn_pose": spawn,
               "spawn_valid": valid, "spawn_d0": d0, "d_start": d_start, "overflow": overflow}
        return {k: v[back] for k, v in out.items()}
