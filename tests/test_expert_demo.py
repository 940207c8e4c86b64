"""The minimum-action expert reaches its targets in straight runs; the demo command writes its pictures and never overwrites."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mindjax.scenes import DEFAULT_MAX_BOXES
from mindjax.cli import EXIT_REFUSED, main
from mindjax.scenes import generate_house
from mindjax.sim import CameraConfig, EnvConfig, Episode, EQAEnv
from mindjax.actions import STOP
from mindjax.sim.rollout import expert_plan, expert_policy, rollout
from mindjax.sim.soak import random_actions

N_HOUSES, N_STEPS = 6, 160


def _free_centers(house):
    free, origin = house.nav_grid()
    return origin + (np.argwhere(free) + 0.5) * house.config.cell_size


@pytest.fixture(scope="module")
def expert_runs():
    env = EQAEnv(EnvConfig(camera=CameraConfig(width=16, height=16), max_actions=N_STEPS))
    houses = [generate_house(s) for s in range(100, 100 + N_HOUSES)]
    rng = np.random.default_rng(0)
    starts, targets = [], []
    for h in houses:
        c = _free_centers(h)
        a = c[rng.integers(len(c))]
        # a target 3-8 m away as the crow flies
        far = c[(np.linalg.norm(c - a, axis=1) > 3) & (np.linalg.norm(c - a, axis=1) < 8)]
        b = far[rng.integers(len(far))] if len(far) else c[rng.integers(len(c))]
        starts.append([a[0], a[1], rng.uniform(-np.pi, np.pi)])
        targets.append(b)
    scenes = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[h.to_arrays(DEFAULT_MAX_BOXES) for h in houses])
    eps = Episode(jnp.asarray(starts, jnp.float32), jnp.asarray(targets, jnp.float32))

    @jax.jit
    def run(keys):
        def one(key, scene, ep):
            st = env.reset(key, scene, ep)
            final, traj = rollout(env, expert_policy(expert_plan(env, st)), st, key, N_STEPS)
            return final, traj, st.info["d_0"]

        return jax.vmap(one)(keys, scenes, eps)

    final, traj, d0 = run(jax.random.split(jax.random.key(0), N_HOUSES))
    return env, scenes, eps, final, jax.tree_util.tree_map(np.asarray, traj), np.asarray(d0)


def test_expert_reaches_target_and_stops(expert_runs):
    _, _, eps, final, traj, d0 = expert_runs
    assert np.all(np.asarray(final.info["terminated"])), "the expert stops by itself"
    assert np.all(np.asarray(final.info["dist_to_target"]) < 0.3)
    xy = np.asarray(final.pose)[:, :2]
    assert np.all(np.linalg.norm(xy - np.asarray(eps.target_xy), axis=1) < 0.35)
    assert np.all(d0 > 1.0)


def test_expert_path_is_near_geodesic(expert_runs):
    """No detours: forwards * 0.25 m ~ d_0 (8-connected grid paths run up to 8% over the true
    shortest path; measured 0.94 to 1.11 d_0 here)."""
    _, _, _, final, traj, d0 = expert_runs
    forwards = (traj.action == 0).sum(axis=1) * 0.25
    assert np.all(forwards >= d0 / 1.09 - 0.35)
    assert np.all(forwards <= 1.2 * d0 + 0.3)


def test_expert_turns_are_bounded(expert_runs):
    """Turns are never wasted and come in one go: no left right after a right (or the reverse), no
    turn run over 180 degrees (20 turns of 9), at most 20 turns to face the path plus 3 a metre
    along it (measured: 2.0 to 4.4 turns a metre in all, start included; the old greedy expert
    turned 4.3 to 6.9 times a metre), and forward runs of at least 3 forwards on average (the
    greedy expert's: 1.9)."""
    _, _, _, final, traj, d0 = expert_runs
    a = np.asarray(traj.action)
    forwards = runs = 0
    for i, n in enumerate(np.asarray(final.info["steps"])):
        s = a[i, :n]
        turn = (s == 1) | (s == 2)
        assert not np.any(turn[:-1] & turn[1:] & (s[:-1] != s[1:])), (i, s.tolist())
        run = 0
        for t in turn:
            run = run + 1 if t else 0
            assert run <= 20, (i, s.tolist())
        assert turn.sum() <= 20 + 3 * d0[i], (i, int(turn.sum()), float(d0[i]))
        fwd = s == 0
        forwards += int(fwd.sum())
        runs += int((fwd & ~np.r_[False, fwd[:-1]]).sum())
    assert forwards / runs >= 3.0, forwards / runs


def test_rewards_sum_to_distance_covered(expert_runs):
    """r_p telescopes: the sum of rewards is d_0 - d_T."""
    _, _, _, final, traj, d0 = expert_runs
    total = traj.reward.sum(axis=1)
    np.testing.assert_allclose(total, d0 - np.asarray(final.info["dist_to_target"]), atol=1e-3)


def test_a_policy_that_never_stops_runs_every_step(expert_runs):
    env, scenes, eps, *_ = expert_runs
    scene = jax.tree_util.tree_map(lambda x: x[0], scenes)
    ep = jax.tree_util.tree_map(lambda x: x[0], eps)

    def moves(state, key):  # forward, left or right, never stop
        return random_actions(key, ())

    final, traj = jax.jit(lambda k: rollout(env, moves, env.reset(k, scene, ep), k, 20))(jax.random.key(3))
    assert not np.any(np.asarray(traj.action) == STOP)
    assert int(final.info["steps"]) == 20


def test_demo_writes_pictures_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--seed", "4", "--steps", "40", "--resolution", "24", "--quiet"]) == 0
    for f in ("topdown.png", "frames.png", "episode.gif", "summary.json"):
        assert (out / f).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["actions"] >= 1 and summary["d_T"] < 0.3 and summary["stopped"]
    assert summary["facing_error_deg"] is None or summary["facing_error_deg"] <= 4.5 + 1.0  # its 9-degree bin
    # an action budget the expert cannot reach the object in: refused, saying why, nothing left behind
    short = tmp_path / "short"
    assert main(["demo", "--out", str(short), "--seed", "1", "--steps", "3", "--resolution", "24", "--quiet"]) \
        == EXIT_REFUSED
    assert "no path" in capsys.readouterr().err and not short.exists()
    before = {f: os.path.getmtime(out / f) for f in os.listdir(out)}
    assert main(["demo", "--out", str(out), "--quiet"]) == EXIT_REFUSED
    assert "already exists" in capsys.readouterr().err
    assert {f: os.path.getmtime(out / f) for f in os.listdir(out)} == before


def test_demo_default_folder_is_fresh(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    os.makedirs("runs/demo")
    (tmp_path / "runs/demo/keep.txt").write_text("mine")
    assert main(["demo", "--seed", "4", "--steps", "40", "--resolution", "24", "--quiet"]) == 0  # same shapes: no recompile
    assert (tmp_path / "runs/demo/keep.txt").read_text() == "mine"
    assert (tmp_path / "runs/demo-2/topdown.png").exists()
