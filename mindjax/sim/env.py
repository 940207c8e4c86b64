"""The EQA navigation environment as pure functions (Brax / MuJoCo Playground style).

    env = EQAEnv()
    state = env.reset(key, scene, Episode(start_pose, target_xy))
    state = env.step(state, action)      # 0 forward, 1 turn left, 2 turn right, 3 stop

`State` is a pytree: the MJX data, the observation (a camera Frame), the
reward (the progressive reward r_p = Dist(s_t) - Dist(s_t+1), geodesic), the
done flag, metrics and info. `info["terminated"]` (the agent chose stop) is
kept apart from `info["truncated"]` (it ran out of actions), since value
bootstrapping needs the difference. Stepping a finished episode leaves it as
it is. Both functions jit and vmap over a batch of *different* houses.

Outside jit, `step` rejects an action id outside 0..3 with a ValueError; inside
jit such an action is carried out as stop and flagged in `info["invalid_action"]`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Optional, Sequence

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mindjax import checks
from mindjax.actions import NUM_ACTIONS, STOP, check_action
from mindjax.scenes.arrays import SceneArrays
from mindjax.scenes.navigation import DistanceField, distance_field, geodesic_distance
from mindjax.sim.camera import CameraConfig, Frame, render
from mindjax.sim.physics import Physics, PhysicsConfig


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    camera: CameraConfig = CameraConfig()
    physics: PhysicsConfig = PhysicsConfig()
    max_actions: int = 100  # an episode is truncated after this many actions

    def __post_init__(self):
        checks.positive_int(self, "max_actions")
        for f, kind in (("camera", CameraConfig), ("physics", PhysicsConfig)):
            if not isinstance(getattr(self, f), kind):
                checks.bad(self, f, f"must be a {kind.__name__}", type(getattr(self, f)).__name__)


@flax.struct.dataclass
class Episode:
    """Where an episode starts and where its target is.

    `distance` optionally carries the target's precomputed distance field (G, G)
    (see `make_episode`); without it `reset` computes one.
    """

    start_pose: jax.Array  # (3,) x, y, yaw
    target_xy: jax.Array  # (2,)
    distance: Optional[jax.Array] = None  # (G, G) geodesic distance field to target_xy


def make_episode(scene: SceneArrays, start_pose, target_xy) -> Episode:
    """An Episode with its distance field computed (jit/vmap it for many episodes)."""
    df = distance_field(scene.free, scene.grid_origin, scene.cell_size, target_xy)
    return Episode(jnp.asarray(start_pose, jnp.float32), jnp.asarray(target_xy, jnp.float32), df.dist)


def random_episodes(rng: np.random.Generator, house, scene: SceneArrays, n: Optional[int] = None,
                    min_distance: float = 1.0) -> Episode:
    """Episodes in `house` (its `scene = house.to_arrays(...)`): a start at a reachable free cell with
    a uniform heading (`House.random_poses`) and a target at another reachable cell at least
    `min_distance` metres away in a straight line, with distance fields (so an AutoResetWrapper pool
    when n is given). n=None: one Episode; else a batch with leading axis n."""
    pts = house.reachable_points()
    k = 1 if n is None else int(n)
    if k <= 0:
        raise ValueError(f"random_episodes: n must be positive (got {n})")
    starts = house.random_poses(rng, k)
    targets = np.empty((k, 2), np.float32)
    for i, s in enumerate(starts):
        far = pts[np.linalg.norm(pts - s[:2], axis=1) >= min_distance]
        if not len(far):
            raise ValueError(f"random_episodes: house {house.seed} has no reachable cell {min_distance} m from "
                             f"{s[:2].round(2).tolist()}; lower min_distance")
        targets[i] = far[rng.integers(len(far))]
    eps = jax.vmap(make_episode, in_axes=(None, 0, 0))(scene, jnp.asarray(starts), jnp.asarray(targets))
    return jax.tree_util.tree_map(lambda x: x[0], eps) if n is None else eps


def stack(trees: Sequence):
    """Pytrees of one structure (the SceneArrays of several houses, Episodes) stacked along a new
    leading axis, for jax.vmap over it; a leaf whose shapes differ is named."""
    trees = list(trees)
    if not trees:
        raise ValueError("stack: nothing to stack")
    paths = jax.tree_util.tree_flatten_with_path(trees[0])[0]
    shapes = [[np.shape(x) for x in jax.tree_util.tree_leaves(t)] for t in trees]
    for i, sh in enumerate(shapes[1:], 1):
        if len(sh) != len(shapes[0]):
            raise ValueError(f"stack: item {i} is not of item 0's structure ({type(trees[i]).__name__})")
        for (path, _), a, b in zip(paths, shapes[0], sh):
            if a != b:
                raise ValueError(f"stack: {jax.tree_util.keystr(path)} is {b} in item {i} but {a} in item 0 "
                                 "(houses of different HouseConfigs or max_boxes?)")
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)


@flax.struct.dataclass
class State:
    data: mjx.Data
    obs: Frame
    reward: jax.Array  # () r_p of the last step
    done: jax.Array  # () bool: terminated or truncated
    metrics: dict[str, jax.Array]
    info: dict[str, Any]
    scene: SceneArrays
    target: DistanceField

    @property
    def pose(self) -> jax.Array:
        return self.data.qpos[..., :3]


class EQAEnv:
    """Navigation in one house towards a target; see the module docstring."""

    def __init__(self, config: EnvConfig = EnvConfig()):
        if not isinstance(config, EnvConfig):
            raise ValueError(f"EQAEnv config must be an EnvConfig (got {type(config).__name__})")
        self.config = config
        self.physics = Physics(config.physics)

    # two envs of one config are the same env (so jit's static-argument cache reuses compilations)
    def __eq__(self, other):
        return type(other) is type(self) and other.config == self.config

    def __hash__(self):
        return hash((type(self), self.config))

    @property
    def num_actions(self) -> int:
        return NUM_ACTIONS

    def observe(self, scene: SceneArrays, pose) -> Frame:
        return render(scene, pose, self.config.camera)

    def reset(self, key: jax.Array, scene: SceneArrays, episode: Episode) -> State:
        del key  # the episode fixes the start; the key is taken for API symmetry with wrappers
        state = self.begin(scene, episode, obs=None)
        return state.replace(obs=self.observe(scene, state.pose))

    def begin(self, scene: SceneArrays, episode: Episode, obs: Optional[Frame]) -> State:
        """`reset`'s state with `obs` in place of the first frame (unrendered): for a caller that
        starts some episodes of a batch mid-stream and renders every slot once afterwards."""
        if episode.distance is None:
            df = distance_field(scene.free, scene.grid_origin, scene.cell_size, episode.target_xy)
        else:
            df = DistanceField(jnp.asarray(episode.distance, jnp.float32), jnp.asarray(scene.grid_origin),
                               jnp.asarray(scene.cell_size), jnp.asarray(episode.target_xy, jnp.float32))
        model = self.physics.house_model(scene)
        data = self.physics.make_data(model, episode.start_pose)
        dist = geodesic_distance(df, data.qpos[:2])
        zero = jnp.float32(0.0)
        info = {
            "terminated": jnp.bool_(False), "truncated": jnp.bool_(False), "invalid_action": jnp.bool_(False),
            "steps": jnp.int32(0), "dist_to_target": dist, "d_0": dist, "r_p": zero,
        }
        return State(
            data=data, obs=obs, reward=zero, done=jnp.bool_(False),
            metrics={"dist_to_target": dist, "r_p": zero}, info=info, scene=scene, target=df,
        )

    # jitted (the env static: envs of one config are equal): inside a caller's jit or vmap it is
    # inlined, and the MJX step is traced once per process for a given batch, whichever program
    # steps the env (about a second each time otherwise)
    @functools.partial(jax.jit, static_argnums=0)
    def transition(self, state: State, action) -> State:
        """Physics, distance and reward for one action; the observation is left as it was."""
        action = jnp.asarray(action, jnp.int32)
        invalid = (action < 0) | (action >= NUM_ACTIONS)
        action = jnp.where(invalid, STOP, action)
        model = self.physics.house_model(state.scene)
        data = self.physics.act(model, state.data, action)
        dist = geodesic_distance(state.target, data.qpos[:2])
        # the soft contact lets the body press into its 4 cm skin (never into the body itself after an
        # action: benchmarks/soak.py), so it can enter gaps that the grid (dilated by the full collision
        # radius) calls blocked, where the distance is inf: hold the
        # last finite distance there, so that r_p stays finite (and still sums to d_0 - d_T)
        dist = jnp.where(jnp.isfinite(dist), dist, state.info["dist_to_target"])
        r_p = state.info["dist_to_target"] - dist
        steps = state.info["steps"] + 1
        terminated = action == STOP
        truncated = (steps >= self.config.max_actions) & ~terminated
        info = dict(state.info, terminated=terminated, truncated=truncated, invalid_action=invalid,
                    steps=steps, dist_to_target=dist, r_p=r_p)
        return state.replace(data=data, reward=r_p, done=terminated | truncated,
                             metrics={"dist_to_target": dist, "r_p": r_p}, info=info)

    def step(self, state: State, action) -> State:
        check_action(action)
        new = self.transition(state, action)
        new = new.replace(obs=self.observe(new.scene, new.data.qpos[:3]))
        # a finished episode stays as it was (scene and target never change within an episode)
        keep = lambda old, nw: jnp.where(state.done, old, nw)  # noqa: E731
        moving = ("data", "obs", "reward", "done", "metrics", "info")
        return new.replace(**{f: jax.tree_util.tree_map(keep, getattr(state, f), getattr(new, f)) for f in moving})


class AutoResetWrapper:
    """Starts a new episode, drawn from a per-house pool, whenever one finishes.

    `reset(key, scene, pool)` takes a pool of E episodes (leading axis E, with
    distance fields; see `make_episode`) for this house. After a step that ends
    an episode, the returned state's reward, done and info describe the step
    that ended it, while data and obs already belong to the next episode
    (the gymnax / PureJaxRL convention). One render per step either way.
    """

    def __init__(self, env: EQAEnv):
        self.env = env
        self.config = env.config

    def reset(self, key: jax.Array, scene: SceneArrays, pool: Episode) -> State:
        if pool.distance is None:
            raise ValueError("AutoResetWrapper.reset: the episode pool needs distance fields (use make_episode)")
        key, sub = jax.random.split(key)
        i = jax.random.randint(sub, (), 0, pool.start_pose.shape[0])
        state = self.env.reset(key, scene, jax.tree_util.tree_map(lambda x: x[i], pool))
        return state.replace(info=dict(state.info, pool=pool, key=key))

    def step(self, state: State, action) -> State:
        check_action(action)
        new = self.env.transition(state, action)
        pool, key = state.info["pool"], state.info["key"]
        key, sub = jax.random.split(key)
        i = jax.random.randint(sub, (), 0, pool.start_pose.shape[0])
        nxt = jax.tree_util.tree_map(lambda x: x[i], pool)
        done = new.done
        df = DistanceField(nxt.distance, new.target.origin, new.target.cell_size, nxt.target_xy)
        target = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), df, new.target)
        qpos = jnp.where(done, nxt.start_pose, new.data.qpos)
        data = new.data.replace(qpos=qpos, qvel=jnp.zeros_like(new.data.qvel))
        d0 = geodesic_distance(df, nxt.start_pose[:2])
        # info is the bookkeeping the next step starts from; metrics describe the step just taken
        info = dict(new.info, key=key)
        info["steps"] = jnp.where(done, 0, info["steps"])
        info["dist_to_target"] = jnp.where(done, d0, info["dist_to_target"])
        info["d_0"] = jnp.where(done, d0, info["d_0"])
        obs = self.env.observe(new.scene, qpos[:3])
        return new.replace(data=data, obs=obs, target=target, info=info)
