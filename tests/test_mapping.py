"""The map navigator (mindjax.sim.mapping): back-projection against stock MuJoCo's rays, the map a
spin on the spot builds against the true navigation grid, no write outside the grid from any pose,
and the navigator reaching the dataset's viewpoints with the camera's own segmentation."""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import scipy.ndimage
from hypothesis import given, settings
from hypothesis import strategies as st

from mindjax.data.storage import SCENE_FIELDS
from mindjax.models.perception import box_classes, semantic_labels
from mindjax.scenes.arrays import DEFAULT_MAX_BOXES, SceneArrays
from mindjax.scenes.generator import generate_house
from mindjax.sim import mapping as M
from mindjax.sim.camera import CameraConfig, render

CAM = CameraConfig()


@functools.cache
def _house(seed):
    return generate_house(seed)


def _pinhole_dirs(pose, config: CameraConfig):
    """(H, W, 3) unit rays of a pinhole camera at `pose`, from the field of view alone (NumPy):
    the reference the mapper's back-projection is checked against, not `camera_rays`."""
    w, h = config.width, config.height
    tx = math.tan(math.radians(config.fov) / 2)
    ty = tx * h / w
    u = (2 * (np.arange(w) + 0.5) / w - 1) * tx
    v = (1 - 2 * (np.arange(h) + 0.5) / h) * ty
    yaw = float(pose[2])
    fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    d = fwd[None, None] + u[None, :, None] * right[None, None] + v[:, None, None] * up[None, None]
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _mujoco_points(house, origin, dirs):
    """(points (H, W, 3), hit (H, W)): stock MuJoCo's mj_multiRay on House.to_mjcf()."""
    model = mujoco.MjModel.from_xml_string(house.to_mjcf())
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    h, w, _ = dirs.shape
    n = h * w
    geom = np.empty(n, np.int32)
    dist = np.empty(n, np.float64)
    mujoco.mj_multiRay(model, data, np.asarray(origin, np.float64), dirs.astype(np.float64).ravel(), None, 1, -1,
                       geom, dist, None, n, 1e6)
    hit = (geom >= 0).reshape(h, w)
    return np.asarray(origin)[None, None] + dirs * np.where(hit, dist.reshape(h, w), 0.0)[..., None], hit


def test_back_projection_matches_mujoco_rays():
    """Each pixel's back-projected point (camera depth along `camera_rays`) is where stock MuJoCo's
    ray through that pixel of a pinhole camera built from the field of view hits the exported house."""
    house = _house(3)
    scene = house.to_arrays(DEFAULT_MAX_BOXES)
    free, origin = house.nav_grid()
    rng = np.random.default_rng(0)
    cells = np.argwhere(free)[rng.choice(int(free.sum()), 4, replace=False)]
    project = jax.jit(lambda s, p: M.back_project(render(s, p, CAM).depth, p, CAM))
    for ij, yaw in zip(cells, rng.uniform(-np.pi, np.pi, 4)):
        pose = np.r_[np.asarray(origin) + (ij + 0.5) * house.config.cell_size, yaw].astype(np.float32)
        pts, hit = jax.device_get(project(scene, jnp.asarray(pose)))
        ref, ref_hit = _mujoco_points(house, [pose[0], pose[1], CAM.eye_height], _pinhole_dirs(pose, CAM))
        assert np.array_equal(hit, ref_hit)
        err = np.linalg.norm(pts - ref, axis=-1)[hit]
        # a ray grazing a box edge may hit either face; all others agree to float precision
        assert np.mean(err < 1e-3) > 0.99, np.sort(err)[-10:]
        assert np.median(err) < 1e-4


def _scene(split, h):
    return SceneArrays(**{f: jnp.asarray(split.scenes[f][h]) for f in SCENE_FIELDS})


@functools.cache
def _spin(config: M.MapConfig):
    yaws = jnp.asarray(np.arange(40) * np.deg2rad(9.0), jnp.float32)

    @jax.jit
    def spin(scene, pose):
        m = M.empty_map(scene.grid_origin, scene.cell_size, scene.free.shape)

        def look(m, yaw):
            p = pose.at[2].set(yaw)
            f = render(scene, p, CAM)
            return M.update(m, f.depth, jnp.zeros_like(f.segmentation), p, CAM, -1, config), None

        m, _ = jax.lax.scan(look, m, yaws)
        return M.known_free(m, config), M.navigable(m, config)

    return spin


def test_spin_on_the_spot_maps_free_space_within_the_true_grid(ds):
    """After 40 turns of 9 degrees at a spawn of each tiny test house, the cells the map calls free
    lie in the true navigation grid dilated by one cell, and a share of the free floor around the
    agent is known; the agent's own cell is navigable."""
    split = ds["test"]
    shares = []
    for h in range(split.n_houses):
        scene = _scene(split, h)
        truth = np.asarray(split.scenes["free"][h])
        near_truth = scipy.ndimage.binary_dilation(truth, np.ones((3, 3), bool))
        origin, cell = np.asarray(split.scenes["grid_origin"][h]), float(split.scenes["cell_size"][h])
        for qi in np.flatnonzero(split.questions["house"] == h)[:2]:
            pose = jnp.asarray(split.questions["start_pose"][qi])
            known, nav = jax.device_get(_spin(M.MapConfig())(scene, pose))
            assert known.sum() >= 50
            bad = np.argwhere(known & ~near_truth)
            assert len(bad) == 0, f"house {h}, pose {np.asarray(pose)}: cells {bad[:5]} believed free are blocked"
            i, j = ((np.asarray(pose[:2]) - origin) // cell).astype(int)
            assert nav[i, j]
            ij = np.argwhere(truth)
            d = np.linalg.norm(origin + (ij + 0.5) * cell - np.asarray(pose[:2]), axis=1)
            shares.append(known[ij[d < 4.0, 0], ij[d < 4.0, 1]].mean())
    assert np.mean(shares) >= 0.1, shares


def _reference_counts(m_origin, shape, cell, pts, weight):
    """np.add.at of `weight` into the cells of float32 pts (..., 2), points outside the grid dropped."""
    out = np.zeros(shape, np.float64)
    ij = np.floor((pts - np.float32(m_origin)) / np.float32(cell))
    ok = (ij[..., 0] >= 0) & (ij[..., 0] < shape[0]) & (ij[..., 1] >= 0) & (ij[..., 1] < shape[1]) & weight
    np.add.at(out, (ij[ok][:, 0].astype(int), ij[ok][:, 1].astype(int)), 1.0)
    return out


_NO_CARVE = M.MapConfig(carve_samples=0)


@functools.cache
def _frame_and_update(config):
    def f(scene, pose, m, target_class):
        fr = render(scene, pose, CAM)
        sem = semantic_labels(fr.segmentation, jnp.arange(scene.box_center.shape[0]) % 7 + 5)
        return fr, sem, M.update(m, fr.depth, sem, pose, CAM, target_class, config)

    return jax.jit(f)


@settings(max_examples=25)
@given(x=st.one_of(st.floats(-6.0, 22.0), st.floats(-1e7, 1e7)), y=st.floats(-6.0, 22.0),
       yaw=st.floats(-4.0, 4.0), off_i=st.integers(-40, 160), off_j=st.integers(-40, 160))
def test_no_write_outside_the_grid_from_any_pose(x, y, yaw, off_i, off_j):
    """From poses in, near and far outside the house, onto a small map grid placed anywhere: the
    evidence in the grid is exactly what falls in it (NumPy's add.at of the same points, the points
    outside dropped, none clipped onto the border), and no value is NaN."""
    house = _house(3)
    scene = house.to_arrays(DEFAULT_MAX_BOXES)
    shape, cell = (24, 24), 0.1
    origin = (np.asarray(scene.grid_origin) + np.array([off_i, off_j]) * cell).astype(np.float32)
    m0 = M.empty_map(origin, cell, shape)
    pose = jnp.asarray([x, y, yaw], jnp.float32)
    fr, sem, m = jax.device_get(_frame_and_update(_NO_CARVE)(scene, pose, m0, 7))
    # the points themselves are the back-projection's (checked against MuJoCo above): here the
    # writes are checked, so the reference bins the same float32 points
    pts, hit = jax.device_get(jax.jit(M.back_project, static_argnums=2)(fr.depth, pose, CAM))
    z = pts[..., 2]
    c = _NO_CARVE
    r = np.linalg.norm(pts[..., :2] - np.asarray(pose[:2]), axis=-1)
    obstacle = hit & (z >= c.floor_height) & (z < c.agent_top)
    floor = hit & (z < c.floor_height) & (r <= c.free_range)
    np.testing.assert_array_equal(m.occupied, _reference_counts(origin, shape, cell, pts[..., :2], obstacle))
    np.testing.assert_array_equal(m.free, _reference_counts(origin, shape, cell, pts[..., :2], floor))
    np.testing.assert_array_equal(m.target, _reference_counts(origin, shape, cell, pts[..., :2],
                                                              hit & (np.asarray(sem) == 7)))
    # with carving: finite, and every carved sample that lands in the grid counted, none outside it
    _, _, mc = jax.device_get(_frame_and_update(M.MapConfig())(scene, pose, m0, 7))
    for g in (mc.free, mc.seen, mc.occupied, mc.top, mc.target):
        assert np.all(np.isfinite(g))
    assert np.all(mc.free >= m.free)
    i, j = np.floor((np.asarray(pose[:2]) - origin) / cell)
    inside = 0 <= i < shape[0] and 0 <= j < shape[1]
    assert mc.visited.sum() == int(inside)


@pytest.fixture(scope="module")
def easy_run(ds):
    """Eight tiny test questions from their T-10 spawns (the expert's heading), true segmentation."""
    from mindjax.data.loader import Loader
    from mindjax.sim.env import EnvConfig, Episode, EQAEnv

    split = ds["test"]
    loader = Loader(ds, "test", 8, target_fields=True)
    idx = loader.indices[np.linspace(0, len(loader.indices) - 1, 8).round().astype(int)]
    b = loader.batch(idx)
    houses = {int(h): generate_house(int(split.house_seed[h]), ds.config.house_config)
              for h in np.unique(split.questions["house"][idx])}
    mb = b.scene.box_center.shape[1]
    house_of = [houses[int(split.questions["house"][q])] for q in idx]
    bc = np.stack([box_classes(h, mb) for h in house_of])
    tc = np.array([M.target_class_of(h, split.questions["referent"][q]) for h, q in zip(house_of, idx)])
    env = EQAEnv(EnvConfig(max_actions=100))
    traj = M.map_rollout(env, b.scene, Episode(b.spawn_pose[:, 0], b.target_pose[:, :2], b.target_distance),
                         jnp.asarray(tc), jnp.asarray(bc), jax.random.key(0))
    return jax.device_get(traj), idx, house_of, np.asarray(b.spawn_valid[:, 0])


def test_navigator_with_true_segmentation_reaches_the_viewpoints(ds, easy_run):
    """From T-10, the navigator finds the object of most questions and stops where the dataset's
    viewpoint rule would accept, facing it (0.4-2.5 m from the referent's footprint, the object
    within 15 degrees of its heading); on some, within 0.5 m of the very viewpoint the dataset drew
    (success: the draw is random among many such cells, so not on all)."""
    traj, idx, house_of, valid = easy_run
    split = ds["test"]
    B = len(idx)
    n = traj.n_actions
    final = traj.poses[n, np.arange(B)]
    d_T = traj.dist[n, np.arange(B)]
    ruled = []
    for k, q in enumerate(idx):
        a = house_of[k].objects[int(split.questions["referent"][q])].aabb
        p = final[k]
        foot = math.hypot(max(a[0] - p[0], p[0] - a[3], 0), max(a[1] - p[1], p[1] - a[4], 0))
        look = math.atan2((a[1] + a[4]) / 2 - p[1], (a[0] + a[3]) / 2 - p[0])
        facing = abs(math.remainder(look - p[2], 2 * math.pi)) <= math.radians(15)
        ruled.append(bool(traj.stopped[k]) and 0.3 <= foot <= 2.6 and facing)
    assert valid.all()
    assert np.any(traj.found, axis=0).sum() >= 7
    assert sum(ruled) >= 6, ruled
    success = traj.stopped & (d_T <= 0.5)
    assert success.sum() >= 2, d_T
    # never a stop away from a viewpoint: every stop came while a viewpoint goal was held
    stops = traj.actions == 3
    assert np.all(traj.goal_kind[stops & traj.active] == M.GOAL_VIEWPOINT)


def test_map_inputs_name_the_question_object_and_the_cameras_classes(ds):
    """Each question's object class is the class the camera's segmentation gives the referent's
    own boxes, and the box classes are the ones perception trains on."""
    from mindjax.eval.map_driver import map_inputs
    from mindjax.train.batches import BatchSampler

    split = ds["test"]
    q = split.questions
    idx = np.arange(0, len(q["house"]), max(1, len(q["house"]) // 12))
    target, boxes = map_inputs(ds, "test", idx)
    trained = BatchSampler(ds, 4, 0, box_class=True, split="test").box_class  # what the perception stage labels with
    for k, i in enumerate(idx):
        h = int(q["house"][i])
        assert np.array_equal(boxes[k], trained[h])
        own = np.flatnonzero(np.asarray(split.scenes["box_object"][h]) == q["referent"][i])
        assert len(own) and np.all(boxes[k][own] == target[k])


def test_map_driver_evaluation_runs_that_navigator_and_the_runs_answerer(ds, easy_run, mind_run, tmp_path, capsys):
    """`evaluate(driver="map-truth")` is the map navigator from the evaluation's spawns: where its
    rollout took no random move, each episode's d_T, actions and stop are the direct rollout's
    (easy_run: the same questions, T-10, the expert's heading). The answer is the run's QA model on
    the last frames. `mindjax eval --driver map` (predicted segmentation) writes its own file."""
    import json

    from mindjax.cli import main
    from mindjax.eval.evaluate import evaluate, load_agent

    traj, idx, _, _ = easy_run
    agent, params, _ = load_agent(mind_run, need_navigator=False)
    res = evaluate(agent, params, ds, "test", max_actions=100, batch_size=8, driver="map-truth", levels=(0,), limit=8)
    eps = res["episodes"]
    assert [e["question"] for e in eps] == [int(i) for i in idx]
    B = len(idx)
    n = traj.n_actions
    planned = ~np.any((traj.goal_kind == M.GOAL_NONE) & traj.active, axis=0)
    assert planned.sum() >= 6
    for k in np.flatnonzero(planned):
        assert eps[k]["episode_length"] == n[k]
        assert eps[k]["stop"] == float(traj.stopped[k])
        assert eps[k]["d_T"] == pytest.approx(float(traj.dist[n[k], k]), abs=1e-5)
    assert res["driver"] == "map-truth" and 0.0 <= res["aggregate"]["T-10"]["accuracy"] <= 1.0
    assert res["aggregate"]["T-10"]["success"] == pytest.approx(
        np.mean(traj.stopped & (traj.dist[n, np.arange(B)] <= 0.5)), abs=1.5 / B)

    run = str(tmp_path / "run")
    import shutil
    shutil.copytree(mind_run, run)
    assert main(["eval", "--run", run, "--driver", "map", "--max-actions", "100", "--batch-size", "8", "--limit", "8",
                 "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["json"].endswith("-map.json")
    with open(out["json"]) as f:
        written = json.load(f)
    assert written["driver"] == "map" and len(written["episodes"]) == 3 * 8


def test_predicted_labels_add_the_question_class_where_its_probability_reaches_the_threshold():
    from scipy.special import softmax

    logits = np.random.default_rng(1).normal(0, 2, (5, 7, 9)).astype(np.float32)
    p = softmax(logits.astype(np.float64), -1)
    for c, thr in ((3, 0.1), (0, 0.3), (-1, 0.1), (3, 1.0)):
        got = np.asarray(M.predicted_labels(jnp.asarray(logits), c, thr))
        want = p.argmax(-1)
        if c >= 0 and thr < 1.0:
            want = np.where(p[..., c] >= thr, c, want)
        assert np.array_equal(got, want), (c, thr)
    assert (np.asarray(M.predicted_labels(jnp.asarray(logits), 3, 0.1)) == 3).sum() > (p.argmax(-1) == 3).sum()
