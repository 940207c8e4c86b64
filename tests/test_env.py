"""The EQA environment (mindjax.sim.env): reset/step under jit + vmap, rewards, episode ends, auto-reset.

All tests share one batch of B different houses and a handful of compiled
functions built once per module (env.step compiles in several seconds).
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mindjax.scenes import DEFAULT_MAX_BOXES
from mindjax.scenes.config import CONTACT_SKIN
from mindjax.scenes.generator import generate_house
from mindjax.scenes.navigation import distance_field, geodesic_distance
from mindjax.sim.camera import CameraConfig
from mindjax.sim.env import AutoResetWrapper, EnvConfig, Episode, EQAEnv, make_episode, random_episodes, stack
from mindjax.actions import FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from mindjax.sim.physics import PhysicsConfig

B = 8  # houses per batch, all different
E = 3  # episodes per house in the auto-reset pool
H = W = 64


def take(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


def leaves_with_paths(tree):
    return [(jax.tree_util.keystr(p), x) for p, x in jax.tree_util.tree_flatten_with_path(tree)[0]]


def assert_trees_equal(a, b, atol=0.0):
    la, lb = leaves_with_paths(a), leaves_with_paths(b)
    assert [p for p, _ in la] == [p for p, _ in lb]
    for (path, x), (_, y) in zip(la, lb):
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape and x.dtype == y.dtype, path
        if atol and np.issubdtype(x.dtype, np.floating):
            np.testing.assert_allclose(x, y, atol=atol, err_msg=path)
        else:
            np.testing.assert_array_equal(x, y, err_msg=path)


def actions(values):
    return jnp.asarray(np.broadcast_to(values, (B,)), jnp.int32)


# ---------------------------------------------------------------------------
# Shared houses, episodes and compiled functions
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def houses():
    return [generate_house(seed) for seed in range(100, 100 + B)]


@pytest.fixture(scope="module")
def scenes(houses):
    return stack([h.to_arrays(DEFAULT_MAX_BOXES) for h in houses])


@pytest.fixture(scope="module")
def pool_poses(houses):
    """starts (B, E, 3) and targets (B, E, 2) on free cells; targets are at least 3 m away (straight line)."""
    rng = np.random.default_rng(0)
    starts, targets = np.zeros((B, E, 3), np.float32), np.zeros((B, E, 2), np.float32)
    for b, h in enumerate(houses):
        free, origin = h.nav_grid()
        xy = np.asarray(origin) + (np.argwhere(free) + 0.5) * h.config.cell_size
        for e in range(E):
            s = xy[rng.integers(len(xy))]
            far = xy[np.linalg.norm(xy - s, axis=1) >= 3.0]
            starts[b, e] = [s[0], s[1], rng.uniform(-np.pi, np.pi)]
            targets[b, e] = far[rng.integers(len(far))]
    return jnp.asarray(starts), jnp.asarray(targets)


@pytest.fixture(scope="module")
def env():
    return EQAEnv(EnvConfig())


@pytest.fixture(scope="module")
def keys():
    return jax.random.split(jax.random.key(0), B)


@pytest.fixture(scope="module")
def vreset(env):
    return jax.jit(jax.vmap(env.reset))


@pytest.fixture(scope="module")
def vstep(env):
    # every test in this module steps through this one function: a retrace anywhere fails
    return jax.jit(jax.vmap(chex.assert_max_traces(env.step, n=1)))


@pytest.fixture(scope="module")
def episode(pool_poses):
    """One episode per house, without a precomputed distance field."""
    starts, targets = pool_poses
    return Episode(starts[:, 0], targets[:, 0])


@pytest.fixture(scope="module")
def state0(vreset, keys, scenes, episode):
    return vreset(keys, scenes, episode)


@pytest.fixture(scope="module")
def pool(scenes, pool_poses):
    """make_episode over houses and their E episodes: an Episode with leading axes (B, E)."""
    per_house = jax.vmap(make_episode, in_axes=(None, 0, 0))
    return jax.jit(jax.vmap(per_house))(scenes, *pool_poses)


@pytest.fixture(scope="module")
def pool_states(vreset, keys, scenes, pool):
    """The plain env reset at each pool episode e (with its precomputed distance field)."""
    return [vreset(keys, scenes, jax.tree.map(lambda x: x[:, e], pool)) for e in range(E)]


# independent distance look-ups, compiled once for the module
_fields = jax.jit(jax.vmap(distance_field))
_geodesic = jax.jit(jax.vmap(geodesic_distance))


@pytest.fixture(scope="module")
def reference_distance(scenes, pool_poses):
    """geodesic distance to episode 0's target, from distance fields computed here (not by the env)."""
    _, targets = pool_poses
    fields = _fields(scenes.free, scenes.grid_origin, scenes.cell_size, targets[:, 0])
    return lambda poses: np.asarray(_geodesic(fields, poses[:, :2]))


# ---------------------------------------------------------------------------
# reset / step under jit + vmap
# ---------------------------------------------------------------------------


def test_reset_over_different_houses(state0, scenes, episode):
    obs = state0.obs
    assert obs.rgb.shape == (B, H, W, 3) and obs.rgb.dtype == jnp.float32
    assert obs.depth.shape == (B, H, W) and obs.segmentation.shape == (B, H, W)
    assert float(obs.rgb.min()) >= 0.0 and float(obs.rgb.max()) <= 1.0
    assert state0.pose.shape == (B, 3)
    np.testing.assert_allclose(state0.pose, episode.start_pose, atol=1e-6)
    assert not bool(state0.done.any()) and not bool(state0.info["terminated"].any())
    np.testing.assert_array_equal(state0.info["steps"], 0)
    np.testing.assert_array_equal(state0.reward, 0.0)
    d = np.asarray(state0.info["dist_to_target"])
    assert np.all(np.isfinite(d)) and np.all(d >= 3.0 - 0.2)
    np.testing.assert_array_equal(state0.info["d_0"], d)
    # the houses really differ, and so do their first frames
    assert len({int(n) for n in scenes.n_boxes}) > 1
    assert len({np.asarray(obs.rgb[b]).tobytes() for b in range(B)}) == B


def test_step_over_different_houses(vstep, state0):
    s1 = vstep(state0, actions(FORWARD))
    assert s1.obs.rgb.shape == (B, H, W, 3) and s1.pose.shape == (B, 3)
    np.testing.assert_array_equal(s1.info["steps"], 1)
    assert not bool(s1.done.any()) and not bool(s1.info["invalid_action"].any())
    moved = np.linalg.norm(np.asarray(s1.pose[:, :2] - state0.pose[:, :2]), axis=1)
    assert np.all(moved > 0.0) and np.all(moved <= 0.25 + 1e-4)
    # the observation is the new pose's, not the old one's
    assert all(not np.array_equal(s1.obs.depth[b], state0.obs.depth[b]) for b in range(B) if moved[b] > 0.1)

    s2 = vstep(s1, actions(TURN_LEFT))
    # a turn does not walk; beside a wall the contact may push the body out of its skin (< CONTACT_SKIN)
    np.testing.assert_allclose(s2.pose[:, :2], s1.pose[:, :2], atol=CONTACT_SKIN)
    np.testing.assert_allclose(s2.pose[:, 2] - s1.pose[:, 2], np.radians(9.0), atol=np.radians(0.5))


def test_step_does_not_retrace(vstep, state0):
    rng = np.random.default_rng(3)
    state = state0
    for _ in range(6):  # new states and new actions of the same shapes: one trace in all
        state = vstep(state, jnp.asarray(rng.integers(0, 3, B), jnp.int32))
    assert state.pose.shape == (B, 3)
    assert vstep._cache_size() == 1


def test_envs_built_inside_traces_step_like_one_built_outside(vstep, state0):
    """An env built inside a jitted function (the RL stages build theirs in their prepare) moves the
    agent there as one built outside does, in two programs in turn: the transition's compiled
    program is shared by equal envs, so what an env holds must not be one trace's values. (A config
    no other test uses, so that the first env of it is built inside a trace; its max_actions moves
    no pose.)"""
    config = EnvConfig(max_actions=17)
    a = actions(FORWARD)
    want = np.asarray(vstep(state0, a).pose)
    for fields in (("pose",), ("pose", "reward")):  # two programs, each building its own env
        got = jax.jit(lambda s, a: [getattr(jax.vmap(EQAEnv(config).transition)(s, a), f) for f in fields])(state0, a)
        np.testing.assert_array_equal(np.asarray(got[0]), want)


# ---------------------------------------------------------------------------
# progressive reward
# ---------------------------------------------------------------------------


def test_progressive_reward_is_geodesic_progress(vstep, state0, reference_distance):
    rng = np.random.default_rng(4)
    state = state0
    np.testing.assert_allclose(state.info["dist_to_target"], reference_distance(state.pose), atol=1e-5)
    total = np.zeros(B)
    for t in range(12):
        a = jnp.asarray(rng.choice([FORWARD, FORWARD, FORWARD, TURN_LEFT, TURN_RIGHT], B), jnp.int32)
        new = vstep(state, a)
        d_prev, d_new = np.asarray(state.info["dist_to_target"]), np.asarray(new.info["dist_to_target"])
        ref = reference_distance(new.pose)
        on_grid = np.isfinite(ref)  # off the grid the env holds the last distance (see the next test)
        np.testing.assert_allclose(d_new[on_grid], ref[on_grid], atol=1e-5, err_msg=f"step {t}")
        np.testing.assert_array_equal(d_new[~on_grid], d_prev[~on_grid])
        np.testing.assert_allclose(new.info["r_p"], d_prev - d_new, atol=1e-6, err_msg=f"step {t}")
        np.testing.assert_array_equal(new.reward, new.info["r_p"])
        np.testing.assert_array_equal(new.metrics["r_p"], new.info["r_p"])
        np.testing.assert_array_equal(new.metrics["dist_to_target"], d_new)
        np.testing.assert_array_equal(new.info["d_0"], state0.info["d_0"])
        total += np.asarray(new.reward)
        state = new
    assert not bool(state.done.any())
    np.testing.assert_allclose(total, state0.info["dist_to_target"] - state.info["dist_to_target"], atol=1e-4)
    assert np.abs(total).max() > 0.1  # the walk did make (or lose) progress


def test_reward_stays_finite_off_the_grid(vreset, vstep, keys):
    """Regression: the soft contact lets the body squeeze (by ~1 cm of its skin) into gaps that the
    navigation grid, dilated by the full collision radius, calls blocked; there geodesic_distance is inf,
    and r_p was -inf, then nan. This walk takes house 2039 into such a pocket (action 21 on)."""
    seeds = np.arange(2032, 2040)
    houses = [generate_house(int(s)) for s in seeds]
    scenes = stack([h.to_arrays(DEFAULT_MAX_BOXES) for h in houses])
    rng = np.random.default_rng(4)
    starts, targets = [], []
    for h in houses:
        free, origin = h.nav_grid()
        xy = np.asarray(origin) + (np.argwhere(free) + 0.5) * h.config.cell_size
        s = xy[rng.integers(len(xy))]
        starts.append([s[0], s[1], rng.uniform(-np.pi, np.pi)])
        targets.append(xy[0])
    walk = rng.choice([FORWARD] * 6 + [TURN_LEFT, TURN_RIGHT], size=(B, 60))
    state = vreset(keys, scenes, Episode(jnp.asarray(starts, jnp.float32), jnp.asarray(targets, jnp.float32)))
    d_0 = np.asarray(state.info["d_0"])
    assert np.all(np.isfinite(d_0))
    off_grid = np.zeros(B, bool)
    total = np.zeros(B)
    for t in range(30):
        new = vstep(state, jnp.asarray(walk[:, t], jnp.int32))
        assert np.all(np.isfinite(new.reward)) and np.all(np.isfinite(new.info["dist_to_target"])), f"step {t}"
        off = ~np.isfinite(np.asarray(_geodesic(new.target, new.pose[:, :2])))
        np.testing.assert_array_equal(np.asarray(new.reward)[off], 0.0)
        off_grid |= off
        total += np.asarray(new.reward)
        state = new
    assert off_grid[-1], "the walk no longer reaches an off-grid pocket in house 2039 (did the physics change?)"
    np.testing.assert_allclose(total, d_0 - np.asarray(state.info["dist_to_target"]), atol=1e-4)


# ---------------------------------------------------------------------------
# termination, truncation, finished episodes
# ---------------------------------------------------------------------------


def test_stop_terminates(vstep, state0):
    s1 = vstep(state0, actions(STOP))
    assert bool(s1.info["terminated"].all()) and not bool(s1.info["truncated"].any())
    assert bool(s1.done.all())
    np.testing.assert_array_equal(s1.pose, state0.pose)
    np.testing.assert_array_equal(s1.reward, 0.0)
    np.testing.assert_array_equal(s1.info["steps"], 1)
    # a finished episode stays exactly as it was, whatever the action
    for a in (FORWARD, TURN_LEFT, STOP):
        assert_trees_equal(vstep(s1, actions(a)), s1)


def _actions_taken(state, n):
    """`state` as if its episode had taken n actions already (the module's compiled step then
    reaches max_actions in a few steps, without a program of its own)."""
    return state.replace(info=dict(state.info, steps=jnp.full_like(state.info["steps"], n)))


def test_running_out_of_actions_truncates(env, vstep, state0):
    n_max = env.config.max_actions
    # first half: the last three actions forwards (truncated); second half: stop as the last (terminated)
    last = actions([FORWARD] * (B // 2) + [STOP] * (B - B // 2))
    s = _actions_taken(state0, n_max - 3)
    for _ in range(2):
        s = vstep(s, actions(FORWARD))
        assert not bool(s.done.any()) and not bool(s.info["truncated"].any())
    s = vstep(s, last)
    half = np.arange(B) < B // 2
    np.testing.assert_array_equal(s.info["steps"], n_max)
    np.testing.assert_array_equal(s.info["truncated"], half)
    np.testing.assert_array_equal(s.info["terminated"], ~half)
    np.testing.assert_array_equal(s.done, True)
    assert_trees_equal(vstep(s, actions(FORWARD)), s)


# ---------------------------------------------------------------------------
# invalid actions
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [7, -1, 4, np.array([0, 7]), np.int32(-2)])
def test_invalid_action_raises_outside_jit(env, state0, bad):
    one = take(state0, 0)
    with pytest.raises(ValueError, match=r"action id -?\d+ outside 0\.\.3"):
        env.step(one, bad)


def test_non_integer_action_raises_outside_jit(env, state0):
    with pytest.raises(ValueError, match="integer"):
        env.step(take(state0, 0), 1.5)


def test_invalid_action_inside_jit_acts_as_stop(vstep, state0):
    a = np.array([7, -1, 100, FORWARD, TURN_LEFT, TURN_RIGHT, STOP, 4])
    assert a.shape == (B,)
    invalid = (a < 0) | (a > 3)
    s1 = vstep(state0, jnp.asarray(a, jnp.int32))
    np.testing.assert_array_equal(s1.info["invalid_action"], invalid)
    stops = invalid | (a == STOP)
    np.testing.assert_array_equal(s1.done, stops)
    np.testing.assert_array_equal(s1.info["terminated"], stops)
    np.testing.assert_array_equal(s1.pose[stops], state0.pose[stops])
    assert np.all(np.linalg.norm(np.asarray(s1.pose - state0.pose)[a == FORWARD, :2], axis=1) > 0)


# ---------------------------------------------------------------------------
# keys and precomputed distance fields
# ---------------------------------------------------------------------------


def test_typed_keys_and_precomputed_distance_field(keys, state0, pool_states, pool, episode):
    assert jnp.issubdtype(keys.dtype, jax.dtypes.prng_key)  # state0 was reset with typed keys
    assert pool.distance.shape == (B, E) + state0.scene.free.shape[1:]
    np.testing.assert_array_equal(pool.start_pose[:, 0], episode.start_pose)
    # the episode with make_episode's distance field resets to the same state as without it
    assert_trees_equal(pool_states[0], state0)


# ---------------------------------------------------------------------------
# auto-reset
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def auto(env):
    wrapper = AutoResetWrapper(env)
    return wrapper, jax.jit(jax.vmap(wrapper.reset)), jax.jit(jax.vmap(wrapper.step))


def _which_start(pose, pool_starts):
    """Index e of the pool start pose each house's pose is (asserting there is one)."""
    err = np.abs(np.asarray(pool_starts) - np.asarray(pose)[:, None, :]).max(axis=-1)  # (B, E)
    assert np.all(err.min(axis=1) < 1e-6), f"pose is none of the pool's start poses (errors {err.min(axis=1)})"
    return err.argmin(axis=1)


def _assert_obs_at_pool_start(obs, e, pool_states):
    for b in range(B):
        ref = pool_states[e[b]].obs
        np.testing.assert_allclose(obs.rgb[b], ref.rgb[b], atol=1e-5)
        np.testing.assert_allclose(obs.depth[b], ref.depth[b], atol=1e-5)
        np.testing.assert_array_equal(obs.segmentation[b], ref.segmentation[b])


def test_auto_reset_starts_a_pool_episode_after_stop(auto, keys, scenes, pool, pool_states, vstep):
    wrapper, areset, astep = auto
    with pytest.raises(ValueError, match="distance"):
        wrapper.reset(keys[0], take(scenes, 0), Episode(pool.start_pose[0], pool.target_xy[0]))

    s = areset(keys, scenes, pool)
    e = _which_start(s.pose, pool.start_pose)
    _assert_obs_at_pool_start(s.obs, e, pool_states)
    np.testing.assert_array_equal(s.info["steps"], 0)

    for t in range(3):
        s = astep(s, actions(FORWARD))
        assert not bool(s.done.any())
        np.testing.assert_array_equal(s.info["steps"], t + 1)
    before = s
    s = astep(s, actions(STOP))
    # reward, done and termination describe the episode that just ended ...
    assert bool(s.done.all()) and bool(s.info["terminated"].all()) and not bool(s.info["truncated"].any())
    np.testing.assert_array_equal(s.reward, 0.0)
    np.testing.assert_array_equal(s.metrics["dist_to_target"], before.info["dist_to_target"])
    # ... while pose, obs and bookkeeping already belong to a fresh episode from the pool
    e = _which_start(s.pose, pool.start_pose)
    _assert_obs_at_pool_start(s.obs, e, pool_states)
    np.testing.assert_array_equal(s.info["steps"], 0)
    for b in range(B):
        ref = pool_states[e[b]]
        np.testing.assert_allclose(s.info["d_0"][b], ref.info["d_0"][b], atol=1e-6)
        np.testing.assert_allclose(s.info["dist_to_target"][b], ref.info["d_0"][b], atol=1e-6)
        np.testing.assert_array_equal(s.target.target[b], pool.target_xy[b, e[b]])
        np.testing.assert_array_equal(s.target.dist[b], pool.distance[b, e[b]])

    # the new episode goes on, just as the plain env would from that start
    s2 = astep(s, actions(FORWARD))
    assert not bool(s2.done.any()) and not bool(s2.info["terminated"].any())
    np.testing.assert_array_equal(s2.info["steps"], 1)
    plain = [vstep(ps, actions(FORWARD)) for ps in pool_states]
    for b in range(B):
        ref = plain[e[b]]
        np.testing.assert_allclose(s2.pose[b], ref.pose[b], atol=1e-4)
        np.testing.assert_allclose(s2.reward[b], ref.reward[b], atol=1e-4)
        np.testing.assert_allclose(s2.info["dist_to_target"][b], ref.info["dist_to_target"][b], atol=1e-4)


def test_auto_reset_after_truncation(auto, keys, scenes, pool):
    wrapper, areset, astep = auto
    s = astep(_actions_taken(areset(keys, scenes, pool), wrapper.config.max_actions - 2), actions(TURN_LEFT))
    assert not bool(s.done.any())
    s = astep(s, actions(TURN_LEFT))
    assert bool(s.info["truncated"].all()) and not bool(s.info["terminated"].any()) and bool(s.done.all())
    _which_start(s.pose, pool.start_pose)
    np.testing.assert_array_equal(s.info["steps"], 0)


# ---------------------------------------------------------------------------
# config validation
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("kwargs, field", [
    ({"max_actions": 0}, "max_actions"), ({"max_actions": -5}, "max_actions"), ({"max_actions": 2.5}, "max_actions"),
    ({"max_actions": "100"}, "max_actions"), ({"camera": None}, "camera"), ({"camera": {"width": 64}}, "camera"),
    ({"physics": None}, "physics"), ({"physics": CameraConfig()}, "physics"),
])
def test_env_config_errors_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"EnvConfig\.{field}"):
        EnvConfig(**kwargs)


def test_env_rejects_a_non_config():
    with pytest.raises(ValueError, match="EnvConfig"):
        EQAEnv(PhysicsConfig())


# ---------------------------------------------------------------------------
# Composing helpers: random episodes, stacking
# ---------------------------------------------------------------------------


def test_random_episodes_start_and_end_on_one_connected_region(houses):
    from scipy import ndimage

    h = houses[0]
    scene = h.to_arrays(DEFAULT_MAX_BOXES)
    eps = random_episodes(np.random.default_rng(3), h, scene, 16, min_distance=2.0)
    assert eps.start_pose.shape == (16, 3) and eps.distance.shape == (16, *scene.free.shape)
    free, origin = h.nav_grid()
    labels, _ = ndimage.label(free)
    cell = lambda xy: tuple(((np.asarray(xy) - origin) // h.config.cell_size).astype(int))  # noqa: E731
    for s, t, d in zip(np.asarray(eps.start_pose), np.asarray(eps.target_xy), np.asarray(eps.distance)):
        assert free[cell(s[:2])] and free[cell(t)] and labels[cell(s[:2])] == labels[cell(t)]
        assert np.linalg.norm(s[:2] - t) >= 2.0 and -np.pi <= s[2] < np.pi
        # the pool's distance field is the target's, and the start reaches it
        assert np.isfinite(float(geodesic_distance(distance_field(scene.free, scene.grid_origin, scene.cell_size, t),
                                                   jnp.asarray(s[:2]))))
        np.testing.assert_array_equal(d, np.asarray(distance_field(scene.free, scene.grid_origin, scene.cell_size, t).dist))
    one = random_episodes(np.random.default_rng(3), h, scene)
    assert one.start_pose.shape == (3,)
    with pytest.raises(ValueError, match="min_distance"):
        random_episodes(np.random.default_rng(0), h, scene, 2, min_distance=1e3)


def test_stack_names_the_leaf_whose_shapes_differ(houses):
    a, b = houses[0].to_arrays(DEFAULT_MAX_BOXES), houses[1].to_arrays(DEFAULT_MAX_BOXES // 2)
    both = stack([a, houses[1].to_arrays(DEFAULT_MAX_BOXES)])
    assert both.box_center.shape == (2, DEFAULT_MAX_BOXES, 3)
    with pytest.raises(ValueError, match=r"\.box_center is .* in item 1"):
        stack([a, b])
    with pytest.raises(ValueError, match="nothing to stack"):
        stack([])


def test_gymnax_view_is_the_auto_reset_env_with_obs_and_key_in(env, auto, keys, scenes, pool):
    from mindjax.sim.gym import INFO_KEYS, GymnaxEQA

    _, areset, astep = auto
    gym = GymnaxEQA(env, observation="rgbd")
    params = jax.vmap(gym.make_params)(scenes, pool)
    greset, gstep = jax.jit(jax.vmap(gym.reset)), jax.jit(jax.vmap(gym.step))
    obs, s = greset(keys, params)
    ref = areset(keys, scenes, pool)
    assert obs.shape == (B, *gym.observation_shape) == (B, H, W, 4)
    np.testing.assert_array_equal(obs[..., :3], ref.obs.rgb)
    np.testing.assert_allclose(obs[..., 3], np.clip(np.asarray(ref.obs.depth) / 10.0, 0, 1), atol=1e-6)
    # the step's key draws the next episode: the same key as the wrapper's own gives its step, bit for bit
    stop = actions(STOP)
    obs1, s1, r, done, info = gstep(jax.vmap(lambda st: st.info["key"])(s), s, stop, params)
    want = astep(ref, stop)
    np.testing.assert_array_equal(s1.pose, want.pose)
    np.testing.assert_array_equal(obs1[..., :3], want.obs.rgb)
    assert bool(done.all()) and set(info) == set(INFO_KEYS)
    np.testing.assert_array_equal(r, want.reward)
    # other keys, other next episodes: over 8 houses x 3 pool episodes, some house starts elsewhere
    starts = [np.asarray(gstep(jax.random.split(jax.random.key(k), B), s, stop, params)[1].pose) for k in range(4)]
    assert any(not np.array_equal(starts[0], x) for x in starts[1:])
    with pytest.raises(ValueError, match="observation"):
        GymnaxEQA(env, observation="pixels")
    with pytest.raises(ValueError, match="pool"):
        gym.make_params(take(scenes, 0), Episode(pool.start_pose[0], pool.target_xy[0]))
