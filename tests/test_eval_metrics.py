"""EmbodiedQA metrics: hand-built episodes, a NumPy loop reference, aggregation, the table."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra import numpy as hnp
from scipy.stats import rankdata

from mindjax.eval import (
    LEVELS,
    METRIC_NAMES,
    aggregate,
    answer_rank,
    episode_metrics,
    in_room,
    reciprocal_rank,
    to_markdown,
)

N, T, A = 4, 5, 6  # shapes of the property test (one compile)


@pytest.fixture(scope="module")
def metrics_fn():
    return jax.jit(episode_metrics)


@pytest.fixture(scope="module")
def rank_fn():
    return jax.jit(answer_rank)


def reference(dist, n_actions, stopped, room, logits, answer, xy, radius=0.5):
    """Plain-loop NumPy version of episode_metrics (success and SPL as Anderson et al. 2018 define
    them, with the geodesic d_0 as the shortest path's length)."""
    out = {k: [] for k in METRIC_NAMES}
    for i, n in enumerate(n_actions):
        d = dist[i, : n + 1]
        rank = 1 + sum(1 for x in logits[i] if x > logits[i, answer[i]])
        path = sum(float(np.hypot(*(xy[i, t + 1] - xy[i, t]))) for t in range(n))
        success = bool(stopped[i]) and d[n] <= radius
        shortest = float(d[0])
        spl = (1.0 if max(path, shortest) == 0 else shortest / max(path, shortest)) if success else 0.0
        row = dict(
            d_0=d[0], d_T=d[n], d_delta=d[0] - d[n], d_min=min(d), r_T=float(room[i, n]),
            r_e=float(any(room[i, : n + 1])), stop=float(stopped[i]), episode_length=float(n),
            path_length=path, success=float(success), oracle_success=float(min(d) <= radius), spl=spl,
            accuracy=float(np.argmax(logits[i]) == answer[i]), rank=float(rank),
            reciprocal_rank=1.0 / rank,
        )
        for k in METRIC_NAMES:
            out[k].append(row[k])
    return {k: np.asarray(v, np.float64) for k, v in out.items()}


def test_hand_built_episodes(metrics_fn):
    nan = np.nan  # past the end of an episode: must be ignored
    dist = np.array(
        [
            [5.0, 4.0, 3.0, 4.0, 6.0, nan],  # closer, then walks away; stops after 4 actions
            [2.0, nan, nan, nan, nan, nan],  # stops at once (n = 0)
            [9.0, 8.0, 7.0, 6.0, 5.0, 4.0],  # runs out of actions (n = T = 5)
        ]
    )
    n = np.array([4, 0, 5])
    stopped = np.array([True, True, False])
    room = np.zeros((3, 6), bool)
    room[0, 2] = True  # in the room mid-episode only
    room[1, 1] = True  # after the end: does not count
    room[2, 5] = True  # in the room at the end
    logits = np.array([[0.0, 3.0, 1.0], [5.0, 1.0, 2.0], [1.0, 2.0, 3.0]])
    answer = np.array([1, 2, 0])
    xy = np.zeros((3, 6, 2))
    xy[0, 1:5, 0] = [0.25, 0.5, 0.5, 0.25]  # forward, forward, a turn on the spot, back: 0.75 m
    xy[0, 5] = 9.0  # after the end: not walked
    xy[2, :, 1] = np.arange(6) * 0.25  # 5 forwards: 1.25 m
    m = {k: np.asarray(v) for k, v in metrics_fn(dist, n, stopped, room, logits, answer, xy).items()}
    assert set(m) == set(METRIC_NAMES)  # (jit returns dicts with sorted keys)
    np.testing.assert_allclose(m["d_0"], [5, 2, 9])
    np.testing.assert_allclose(m["d_T"], [6, 2, 4])
    np.testing.assert_allclose(m["d_delta"], [-1, 0, 5])
    np.testing.assert_allclose(m["d_min"], [3, 2, 4])
    assert m["d_min"][0] < m["d_T"][0]
    np.testing.assert_array_equal(m["r_T"], [0, 0, 1])
    np.testing.assert_array_equal(m["r_e"], [1, 0, 1])
    np.testing.assert_array_equal(m["stop"], [1, 1, 0])
    np.testing.assert_array_equal(m["episode_length"], [4, 0, 5])
    np.testing.assert_allclose(m["path_length"], [0.75, 0, 1.25])
    np.testing.assert_array_equal(m["success"], [0, 0, 0])  # none ends within 0.5 m
    np.testing.assert_array_equal(m["spl"], [0, 0, 0])
    np.testing.assert_array_equal(m["accuracy"], [1, 0, 0])
    np.testing.assert_array_equal(m["rank"], [1, 2, 3])
    np.testing.assert_allclose(m["reciprocal_rank"], [1, 0.5, 1 / 3], rtol=1e-6)
    assert all(v.dtype == np.float32 and v.shape == (3,) for v in m.values())


def test_success_oracle_success_and_spl_by_hand(metrics_fn):
    """Four walks along x towards a target at x = 2 m (d = 2 - x): one stops 0.45 m short (success),
    one 0.6 m short (failure), one passes within 0.1 m but runs out of actions (oracle success
    only), one detours 1 m before it stops on the target (SPL 2 / 3)."""
    T_ = 8
    x = np.zeros((4, T_ + 1))
    x[0, 1:] = np.minimum(np.arange(1, T_ + 1) * 0.25, 1.55)  # stops after 7 actions at 1.55 m
    x[1, 1:] = np.minimum(np.arange(1, T_ + 1) * 0.25, 1.4)
    x[2] = [0, 0.5, 1.0, 1.5, 1.9, 1.5, 1.0, 0.5, 0.0]
    x[3] = [0, -0.25, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0, 2.0]
    xy = np.stack([x, np.zeros_like(x)], -1)
    dist = np.abs(2.0 - x)
    n = np.array([7, 7, 8, 7])
    stopped = np.array([True, True, False, True])
    room, logits, answer = np.zeros((4, T_ + 1), bool), np.zeros((4, 3)), np.zeros(4, np.int32)
    m = {k: np.asarray(v) for k, v in metrics_fn(dist, n, stopped, room, logits, answer, xy).items()}
    np.testing.assert_array_equal(m["success"], [1, 0, 0, 1])
    np.testing.assert_array_equal(m["oracle_success"], [1, 0, 1, 1])
    np.testing.assert_allclose(m["path_length"], [1.55, 1.4, 3.8, 3.0], atol=1e-6)
    np.testing.assert_allclose(m["spl"], [1.0, 0.0, 0.0, 2.0 / 3.0], atol=1e-6)  # l = d_0 = 2 m
    wide = jax.jit(episode_metrics, static_argnames="success_radius")(dist, n, stopped, room, logits, answer, xy,
                                                                        success_radius=0.7)
    np.testing.assert_array_equal(wide["success"], [1, 1, 0, 1])


def test_an_expert_that_stops_one_step_short(metrics_fn):
    """The expert's walk to a target 2 m ahead, and the same walk stopping one forward (0.25 m)
    short, a 9-degree turn on the spot, or two forwards short: against the NumPy reference, and by
    hand. One forward short still succeeds at the 0.5 m radius (d_T 0.25 m, SPL 1: a shorter path
    than d_0 is no detour) but not at 0.2 m; two forwards short (0.5 m) sits on the radius."""
    T_ = 9
    x = np.zeros((4, T_ + 1))
    steps = np.arange(1, T_ + 1) * 0.25
    x[0, 1:] = np.minimum(steps, 2.0)  # 8 forwards, then the stop
    x[1, 1:] = np.minimum(steps, 1.75)  # 7 forwards: one short
    x[2, 1:] = np.minimum(steps, 2.0)  # 8 forwards and a turn on the spot (the pose does not move)
    x[3, 1:] = np.minimum(steps, 1.5)  # 6 forwards: two short
    xy = np.stack([x, np.zeros_like(x)], -1)
    dist = np.abs(2.0 - x)
    n = np.array([8, 7, 9, 6])
    stopped = np.ones(4, bool)
    room, logits, answer = np.zeros((4, T_ + 1), bool), np.zeros((4, 3)), np.zeros(4, np.int32)
    m = {k: np.asarray(v) for k, v in metrics_fn(dist, n, stopped, room, logits, answer, xy).items()}
    ref = reference(dist, n, stopped, room, logits, answer, xy)
    for k in METRIC_NAMES:
        np.testing.assert_allclose(m[k], ref[k], rtol=1e-6, atol=1e-6, err_msg=k)
    np.testing.assert_allclose(m["d_T"], [0, 0.25, 0, 0.5], atol=1e-6)
    np.testing.assert_allclose(m["d_min"], [0, 0.25, 0, 0.5], atol=1e-6)
    np.testing.assert_array_equal(m["success"], [1, 1, 1, 1])
    np.testing.assert_allclose(m["spl"], [1, 1, 1, 1], atol=1e-6)
    np.testing.assert_array_equal(m["stop"], [1, 1, 1, 1])
    tight = jax.jit(episode_metrics, static_argnames="success_radius")(dist, n, stopped, room, logits, answer, xy,
                                                                         success_radius=0.2)
    tight_ref = reference(dist, n, stopped, room, logits, answer, xy, radius=0.2)
    np.testing.assert_array_equal(tight["success"], [1, 0, 1, 0])
    np.testing.assert_array_equal(tight["success"], tight_ref["success"])
    np.testing.assert_allclose(tight["spl"], tight_ref["spl"], atol=1e-6)


def test_rank_matches_scipy_with_ties(rank_fn):
    rng = np.random.default_rng(0)
    logits = rng.integers(0, 4, size=(64, 7)).astype(np.float32)  # many ties
    answer = rng.integers(0, 7, size=64)
    expected = [rankdata(-row, method="min")[a] for row, a in zip(logits, answer)]
    np.testing.assert_array_equal(rank_fn(logits, answer), expected)
    assert rank_fn(logits, answer).dtype == jnp.int32
    np.testing.assert_allclose(reciprocal_rank(logits, answer), 1.0 / np.asarray(expected))
    # batch dims broadcast: (2, 32, A)
    np.testing.assert_array_equal(
        rank_fn(logits.reshape(2, 32, 7), answer.reshape(2, 32)), np.reshape(expected, (2, 32))
    )


@settings(max_examples=25)
@given(
    dist=hnp.arrays(np.float32, (N, T + 1), elements=st.floats(0, 20, width=32)),
    n=hnp.arrays(np.int32, (N,), elements=st.integers(0, T)),
    stopped=hnp.arrays(bool, (N,)),
    room=hnp.arrays(bool, (N, T + 1)),
    logits=hnp.arrays(np.float32, (N, A), elements=st.integers(-2, 2).map(float)),
    answer=hnp.arrays(np.int32, (N,), elements=st.integers(0, A - 1)),
    xy=hnp.arrays(np.float32, (N, T + 1, 2), elements=st.floats(-5, 5, width=32)),
)
def test_matches_numpy_reference(metrics_fn, dist, n, stopped, room, logits, answer, xy):
    m = metrics_fn(dist, n, stopped, room, logits, answer, xy)
    ref = reference(dist, n, stopped, room, logits, answer, xy)
    for k in METRIC_NAMES:
        np.testing.assert_allclose(m[k], ref[k], rtol=1e-6, atol=1e-5, err_msg=k)
    assert np.all(m["d_min"] <= m["d_T"]) and np.all(m["d_min"] <= m["d_0"])


def test_in_room_points_edges_and_none():
    rects = jnp.array([[0.0, 0.0, 2.0, 1.0], [2.0, 0.0, 5.0, 3.0]])
    xy = jnp.array([[1.0, 0.5], [3.0, 0.5], [2.0, 1.0], [0.0, 0.0], [5.0, 3.0], [6.0, 1.0]])
    np.testing.assert_array_equal(in_room(rects, 0, xy), [1, 0, 1, 1, 0, 0])
    np.testing.assert_array_equal(in_room(rects, 1, xy), [0, 1, 1, 0, 1, 0])
    np.testing.assert_array_equal(in_room(rects, -1, xy), [0] * 6)
    assert in_room(rects, 0, jnp.array([1.0, 0.5])).shape == ()


def test_in_room_jit_vmap_over_houses():
    rects = jnp.array(  # 3 houses, 2 rooms each
        [[[0, 0, 1, 1], [1, 0, 2, 1]], [[0, 0, 4, 4], [4, 0, 8, 4]], [[0, 0, 1, 1], [5, 5, 6, 6]]],
        jnp.float32,
    )
    target = jnp.array([1, 0, -1])
    xy = jnp.array([[[1.5, 0.5], [0.5, 0.5]], [[3.0, 3.0], [5.0, 1.0]], [[0.5, 0.5], [5.5, 5.5]]])
    got = jax.jit(jax.vmap(in_room))(rects, target, xy)
    np.testing.assert_array_equal(got, [[1, 0], [1, 0], [0, 0]])


def test_episode_metrics_vmap_over_batches(metrics_fn):
    rng = np.random.default_rng(1)
    B = 2
    args = (
        rng.uniform(0, 10, (B, N, T + 1)).astype(np.float32),
        rng.integers(0, T + 1, (B, N)),
        rng.random((B, N)) < 0.5,
        rng.random((B, N, T + 1)) < 0.5,
        rng.normal(size=(B, N, A)).astype(np.float32),
        rng.integers(0, A, (B, N)),
        rng.uniform(0, 3, (B, N, T + 1, 2)).astype(np.float32),
    )
    batched = jax.jit(jax.vmap(episode_metrics))(*args)
    for b in range(B):
        one = metrics_fn(*(a[b] for a in args))
        for k in METRIC_NAMES:
            np.testing.assert_allclose(batched[k][b], one[k], err_msg=k)


def test_aggregate_ignores_and_counts_invalid():
    per = {
        "d_T": np.array([1.0, 3.0, 100.0, 2.0, 4.0, -50.0]),
        "stop": np.array([1, 0, 1, 1, 1, 0]),
    }
    level = np.array([0, 0, 0, 1, 1, 1])
    valid = np.array([True, True, False, True, True, False])
    agg = aggregate(per, level, valid)
    assert list(agg) == [*LEVELS, "all"]
    assert agg["T-10"] == {"d_T": 2.0, "stop": 0.5, "n": 2, "n_invalid": 1}
    assert agg["T-30"] == {"d_T": 3.0, "stop": 1.0, "n": 2, "n_invalid": 1}
    assert agg["T-50"] == {"d_T": None, "stop": None, "n": 0, "n_invalid": 0}
    assert agg["all"] == {"d_T": 2.5, "stop": 0.75, "n": 4, "n_invalid": 2}
    # the invalid episodes' values do not matter
    per2 = {k: np.where(valid, v, 7.0) for k, v in per.items()}
    assert aggregate(per2, level, valid) == agg
    with pytest.raises(ValueError, match="level"):
        aggregate(per, np.array([0, 0, 0, 1, 1, 3]), valid)
    with pytest.raises(ValueError, match="shape"):
        aggregate({"d_T": np.zeros(5)}, level, valid)


def test_aggregate_of_episode_metrics_and_markdown(metrics_fn):
    dist = np.array([[4.0, 3.0, 2.0], [6.0, 5.0, 5.0], [1.0, 1.0, 1.0]], np.float32)
    m = metrics_fn(
        dist, np.array([2, 1, 0]), np.array([True, False, True]), np.zeros((3, 3), bool),
        np.eye(3, dtype=np.float32), np.array([0, 2, 2]), np.zeros((3, 3, 2), np.float32),
    )
    agg = aggregate(m, np.array([0, 0, 2]), np.array([True, True, False]))
    assert agg["T-10"]["d_T"] == pytest.approx(3.5) and agg["T-10"]["accuracy"] == 0.5
    assert agg["T-10"]["rank"] == pytest.approx(1.5)
    table = to_markdown(agg)
    lines = table.strip().splitlines()
    assert lines[0] == "| level | n | n_invalid | " + " | ".join(METRIC_NAMES) + " |"
    assert len(lines) == 2 + 4
    assert lines[2].startswith("| T-10 | 2 | 0 | 5.000 | 3.500 | 1.500 | 3.500 |")
    assert "| 0.500 |" in lines[2] and "| 1.500 | 0.750 |" in lines[2]
    assert lines[3] == "| T-30 | 0 | 0 | " + " | ".join(["–"] * len(METRIC_NAMES)) + " |"
    assert lines[4].startswith("| T-50 | 0 | 1 | – |")
    assert lines[5].startswith("| all | 2 | 1 | 5.000 |")
    short = to_markdown(agg, metrics=("d_T",)).splitlines()
    assert short[0] == "| level | n | n_invalid | d_T |" and short[2] == "| T-10 | 2 | 0 | 3.500 |"
