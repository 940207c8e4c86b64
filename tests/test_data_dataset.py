"""The generated dataset: splits, expert replay, spawns, determinism and resume, the on-disk
format and its checks, the stats command and the training loader.

One tiny dataset is generated per test session (the `tiny` fixture of conftest.py, about a
minute on two cores); every test reads it.
"""

import json
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mindjax.cli import EXIT_REFUSED, main
from mindjax.data import DatasetError, SPLITS, answer_from_ground_truth, load_dataset, preset, verify
from mindjax.data.generate import demonstrator, generate
from mindjax.data.loader import Loader
from mindjax.data.questions import QUESTION_TYPES
from mindjax.data.stats import dataset_stats
from mindjax.scenes import generate_house
from mindjax.sim.camera import render
from mindjax.sim.env import EQAEnv, Episode


def _files(path):
    out = {}
    for root, _, names in os.walk(path):
        for n in names:
            p = os.path.join(root, n)
            with open(p, "rb") as f:
                out[os.path.relpath(p, path)] = f.read()
    return out


def test_splits_share_no_house_and_houses_match_their_seeds(ds):
    seeds = {s: set(ds[s].house_seed.tolist()) for s in SPLITS}
    assert all(seeds[s] for s in SPLITS)
    assert not (seeds["train"] & seeds["val"]) and not (seeds["train"] & seeds["test"]) and not (seeds["val"] & seeds["test"])
    houses = json.load(open(os.path.join(ds.path, "houses.json")))
    assert len(houses) == ds.config.n_houses
    for h in houses[:5]:
        assert generate_house(h["seed"]).fingerprint() == h["fingerprint"]


def test_stored_answers_match_the_regenerated_houses(ds):
    n = 0
    for s in SPLITS:
        sp = ds[s]
        for i in range(len(sp.text)):
            house = generate_house(int(sp.house_seed[sp.questions["house"][i]]))
            qt = QUESTION_TYPES[sp.questions["type"][i]]
            assert answer_from_ground_truth(house, qt, sp.text[i]) == sp.answer_text[i]
            assert ds.vocab["answer"][sp.questions["answer"][i]] == sp.answer_text[i]
            n += 1
    assert n > 100


def test_expert_replay_success_and_targets(ds):
    rep = ds.report["expert"]
    assert rep["replay_success"] >= 0.99
    assert rep["failed"] == ds.report["dropped"]["expert_failed"]
    cfg = ds.config
    for s in SPLITS:
        q = ds[s].questions
        two = q["subject"] >= 0
        assert (q["target_visible"][:, 0] >= cfg.min_visible).all()
        assert (q["target_visible"][two, 1] >= cfg.min_visible).all()
        assert (q["final_visible"][:, 0] >= cfg.min_visible).all()
        assert (np.linalg.norm(q["final_pose"][:, :2] - q["target_pose"][:, :2], axis=1) <= cfg.success_radius).all()
        # the viewpoint is in the question's room, success_radius from its walls, so the expert ends in it
        rect = ds[s].scenes["room_rect"][q["house"], q["room"]]
        for pose, margin in ((q["target_pose"], cfg.success_radius - 1e-5), (q["final_pose"], 0.0)):
            inside = np.minimum(np.minimum(pose[:, 0] - rect[:, 0], rect[:, 2] - pose[:, 0]),
                                np.minimum(pose[:, 1] - rect[:, 1], rect[:, 3] - pose[:, 1]))
            assert (inside >= margin).all(), (s, np.flatnonzero(inside < margin))
        n = q["n_actions"]
        acts = q["actions"].astype(int)
        assert ((acts >= 0).sum(1) == n).all()
        assert (acts[np.arange(len(n)), n - 1] == 3).all(), "every path ends with stop"
        assert ((acts[:, :][acts >= 0] >= 0) & (acts[acts >= 0] <= 3)).all()


def test_spawns_are_poses_T_actions_before_the_arrival(ds):
    """Spawn T is the expert pose T actions before the path reaches the target's position (its last
    forward), so the final turns on the spot do not count and a T-10 spawn is not on the target."""
    own = ds["train"].questions["recovers"] < 0  # the questions' own paths
    q = {k: v[own] for k, v in ds["train"].questions.items()}
    n, acts = q["n_actions"], q["actions"].astype(int)
    arrival = np.array([1 + np.flatnonzero(a[:k] == 0).max() if (a[:k] == 0).any() else 0
                        for a, k in zip(acts, n)])
    assert all(set(a[r:k - 1]) <= {1, 2} for a, r, k in zip(acts, arrival, n)), "only turns after arrival"
    for k, T in enumerate((10, 30, 50)):
        valid = q["spawn_valid"][:, k]
        assert np.array_equal(valid, arrival - T >= 0)
        i = np.flatnonzero(valid)
        assert np.allclose(q["spawn_pose"][i, k], q["expert_poses"][i, arrival[i] - T])
        assert np.isfinite(q["spawn_d0"][i, k]).all() and (q["spawn_d0"][i, k] >= 0).all()
    t50, t10 = q["spawn_valid"][:, 2], q["spawn_valid"][:, 0]
    assert (q["spawn_d0"][t50, 2] >= q["spawn_d0"][t50, 0] - 1e-3).mean() > 0.9
    assert t10.mean() > 0.9 and t50.mean() < t10.mean()
    assert (q["spawn_d0"][t10, 0] <= 0.3).mean() < 0.15, "T-10 spawns mostly away from the target"


def test_replay_in_the_env_independently(ds):
    """Replay three stored demonstrations with EQAEnv.step (not the generator's scan)."""
    sp = ds["test"]
    demo = demonstrator(ds.config)
    env = EQAEnv(demo.env.config)
    step, reset = jax.jit(env.step), jax.jit(env.reset)
    q = sp.questions
    for i in range(3):
        scene = jax.tree_util.tree_map(lambda x: jnp.asarray(x[q["house"][i]]), _scene(sp))
        state = reset(jax.random.key(0), scene, Episode(q["start_pose"][i], q["target_pose"][i, :2]))
        for a in q["actions"][i][: q["n_actions"][i]]:
            state = step(state, jnp.int32(a))
        pose = np.asarray(state.pose)
        assert np.linalg.norm(pose[:2] - q["target_pose"][i, :2]) <= ds.config.success_radius
        seg = np.asarray(state.obs.segmentation)
        obj = np.where(seg >= 0, np.asarray(scene.box_object)[np.clip(seg, 0, None)], -1)
        assert (obj == q["referent"][i]).mean() >= ds.config.min_visible
        assert bool(state.info["terminated"])


def test_recovery_demonstrations(ds):
    """The train split's recovery demonstrations: rows after its questions, one per question at
    most, never selected, with their question's text, answer and target and an expert path of
    their own from a pose recovery_range m from the viewpoint to it (replayed, with the stop);
    the other splits have none. BatchSampler(recovery=0.5) adds exactly the rows of its questions."""
    from mindjax.train.batches import BatchSampler

    sp, cfg = ds["train"], ds.config
    q = sp.questions
    rec = np.flatnonzero(q["recovers"] >= 0)
    own = q["recovers"][rec]
    assert len(rec) >= 0.9 * len(sp), "nearly every question has one"
    assert (rec >= len(q["type"]) - len(rec)).all() and len(set(own.tolist())) == len(own)
    assert (q["recovers"][own] == -1).all() and not sp.selected[rec].any()
    for f in ("house", "tokens", "answer", "referent", "subject", "room", "target_pose"):
        assert np.array_equal(q[f][rec], q[f][own]), f
    assert [sp.text[i] for i in rec] == [sp.text[i] for i in own]
    d = np.linalg.norm(q["start_pose"][rec, :2] - q["target_pose"][rec, :2], axis=1)
    lo, hi = cfg.recovery_range
    assert ((d >= lo - 1e-5) & (d <= hi + 1e-5)).all()
    assert not np.allclose(q["start_pose"][rec], q["start_pose"][own])
    assert np.allclose(q["expert_poses"][rec, 0], q["start_pose"][rec])
    n = q["n_actions"][rec]
    assert (q["actions"][rec, n - 1] == 3).all() and (q["final_visible"][rec, 0] >= cfg.min_visible).all()
    assert (np.linalg.norm(q["final_pose"][rec, :2] - q["target_pose"][rec, :2], axis=1) <= cfg.success_radius).all()
    assert n.mean() < q["n_actions"][own].mean(), "they start near the target"
    for s in ("val", "test"):
        assert (ds[s].questions["recovers"] < 0).all()
    plain = BatchSampler(ds, 4, 0).loader.indices
    both = BatchSampler(ds, 4, 0, recovery=0.5).loader.indices
    assert np.array_equal(np.sort(both), np.sort(np.r_[plain, rec[sp.selected[own]]]))
    sub = BatchSampler(ds, 4, 0, questions=20).loader.indices
    sub_both = BatchSampler(ds, 4, 0, questions=20, recovery=0.5).loader.indices
    assert np.array_equal(np.sort(sub_both), np.sort(np.r_[sub, np.flatnonzero(np.isin(q["recovers"], sub))]))
    assert len(sub_both) > len(sub)


def test_recovery_share_of_an_epoch(ds):
    """BatchSampler(recovery=s): an epoch holds as many rows as the questions and their recovery
    demonstrations, a share s of them recovery demonstrations, each pool drawn per epoch as a run
    of permutations (no row twice before every row once); its batches hand out exactly those rows;
    0 reads the questions alone, in the order the loader draws."""
    from mindjax.train.batches import BatchSampler

    q = ds["train"].questions
    plain = BatchSampler(ds, 4, 0)
    assert np.array_equal(plain.epoch_rows(3), plain.loader.order(jax.random.fold_in(plain.key, 3)))
    nq = len(plain.questions)
    for share in (0.25, 0.75):
        data = BatchSampler(ds, 4, 0, recovery=share)
        nr = len(data.recovery)
        size = nq + nr
        k = int(round(share * size))
        assert data.recovery_per_epoch == k and len(data) == -(-size // 4) and nr >= 0.9 * nq
        picked = []
        for e in range(3):
            rows = data.epoch_rows(e)
            own, rec = rows[q["recovers"][rows] < 0], rows[q["recovers"][rows] >= 0]
            assert len(rows) == size and len(rec) == k
            assert set(own.tolist()) <= set(plain.questions.tolist())
            assert set(rec.tolist()) <= set(data.recovery.tolist())
            for part, pool in ((own, nq), (rec, nr)):  # every row once before any twice
                counts = np.bincount(part)[np.unique(part)]
                assert counts.max() - (counts.min() if len(np.unique(part)) == pool else 0) <= 1
            picked.append(set(rec.tolist()))
            handed = [data.rows_at(e * len(data) + i) for i in range(len(data))]
            assert np.array_equal(np.concatenate([i[v] for i, v in handed]), rows)
        assert picked[0] != picked[1] or share > 0.5, "each epoch draws its own subset"
    half = BatchSampler(ds, 4, 0, recovery=nr / size)
    assert np.array_equal(np.sort(half.epoch_rows(0)), half.loader.indices), "its natural share: every row once"
    with pytest.raises(ValueError, match="recovery"):
        BatchSampler(ds, 4, 0, recovery=1.0)


def _scene(sp):
    from mindjax.scenes.arrays import SceneArrays

    return SceneArrays(**sp.scenes)


def test_render_from_stored_poses(ds):
    sp = ds["val"]
    q = sp.questions
    scene = jax.tree_util.tree_map(lambda x: jnp.asarray(x[q["house"][0]]), _scene(sp))
    frame = render(scene, q["target_pose"][0], demo_cam(ds))
    assert frame.rgb.shape == (64, 64, 3)


def demo_cam(ds):
    return demonstrator(ds.config).env.config.camera


def test_resume_is_byte_identical(tmp_path):
    cfg = preset("tiny", n_houses=3)
    full, part = str(tmp_path / "full"), str(tmp_path / "part")
    generate(full, cfg, seed=3, workers=1, progress=False)
    assert generate(part, cfg, seed=3, workers=2, progress=False, stop_after=2) == {}  # "killed" half-way
    assert not os.path.exists(os.path.join(part, "manifest.json"))
    done = sorted(f for f in os.listdir(os.path.join(part, ".partial")) if f.endswith(".pkl"))
    assert 1 <= len(done) < 3
    # resuming with another seed is refused, not mixed in, and the houses already done stay
    with pytest.raises(FileExistsError, match="different config or seed"):
        generate(part, cfg, seed=4, workers=1, progress=False)
    assert sorted(f for f in os.listdir(os.path.join(part, ".partial")) if f.endswith(".pkl")) == done
    generate(part, cfg, seed=3, workers=1, progress=False)
    a, b = _files(full), _files(part)
    assert a.keys() == b.keys() and all(a[k] == b[k] for k in a)
    assert not os.path.exists(os.path.join(part, ".partial"))


def test_never_overwrites(tiny, tmp_path):
    before = _files(tiny)
    with pytest.raises(FileExistsError, match="overwrite"):
        generate(tiny, preset("tiny"), seed=0, progress=False)
    assert main(["data", "generate", "--preset", "tiny", "--out", tiny, "--quiet"]) == EXIT_REFUSED
    assert _files(tiny) == before
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError):
        generate(str(busy), preset("tiny"), seed=0, progress=False)
    assert (busy / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("damage", ["missing", "truncated", "altered"])
def test_damaged_files_are_named(tiny, tmp_path, damage, capsys):
    bad = str(tmp_path / "bad")
    shutil.copytree(tiny, bad)
    victim = os.path.join(bad, "train", "q_actions.npy")
    if damage == "missing":
        os.remove(victim)
    elif damage == "truncated":
        data = open(victim, "rb").read()
        open(victim, "wb").write(data[: len(data) // 2])
    else:
        data = bytearray(open(victim, "rb").read())
        data[-1] ^= 1
        open(victim, "wb").write(bytes(data))
    with pytest.raises(DatasetError, match=f"q_actions.npy: {damage}"):
        load_dataset(bad)
    capsys.readouterr()
    assert main(["data", "stats", bad]) != 0
    assert "q_actions.npy" in capsys.readouterr().err


def test_unknown_version_and_missing_manifest(tiny, tmp_path, capsys):
    bad = str(tmp_path / "v99")
    shutil.copytree(tiny, bad)
    m = json.load(open(os.path.join(bad, "manifest.json")))
    m["format_version"] = 99
    json.dump(m, open(os.path.join(bad, "manifest.json"), "w"))
    with pytest.raises(DatasetError, match="manifest.json: format version 99"):
        verify(bad)
    assert main(["data", "stats", bad, "--json"]) != 0
    assert "manifest.json" in capsys.readouterr().err
    os.remove(os.path.join(bad, "manifest.json"))
    with pytest.raises(DatasetError, match="manifest.json: missing"):
        load_dataset(bad)


@pytest.mark.parametrize("version,why", [(1, "old greedy expert"), (2, "count the final turns on the spot"),
                                         (3, "outside the question's room"), (4, "no recovery demonstrations")])
def test_old_format_versions_are_refused_with_a_regenerate_message(tiny, tmp_path, capsys, version, why):
    """A dataset of format version 1 (the old greedy expert's paths), 2 (spawns counted from the
    stop) or 3 (viewpoints that could lie past a doorway) is refused by name and version with the reason and the command that regenerates it;
    `mindjax train` on it exits non-zero and writes nothing."""
    old = str(tmp_path / f"v{version}")
    shutil.copytree(tiny, old)
    m = json.load(open(os.path.join(old, "manifest.json")))
    m["format_version"] = version
    json.dump(m, open(os.path.join(old, "manifest.json"), "w"))
    with pytest.raises(DatasetError, match=rf"manifest.json: dataset format version {version} is no longer "
                                           rf"read.*{why}.*Regenerate it: mindjax data generate --preset tiny --out"):
        load_dataset(old)
    capsys.readouterr()
    run = tmp_path / "run"
    assert main(["train", "qa", "--data", old, "--run", str(run), "--steps", "1", "--quiet"]) != 0
    err = capsys.readouterr().err
    assert f"format version {version}" in err and "mindjax data generate" in err
    assert not run.exists(), "nothing written"
    assert main(["data", "stats", old]) != 0
    assert f"format version {version}" in capsys.readouterr().err


def test_stats_json(tiny, capsys):
    capsys.readouterr()
    assert main(["data", "stats", tiny, "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert st["houses_shared_between_splits"] == 0
    assert st["expert_replay_success"] >= 0.99
    assert set(st["blindfold_accuracy"]) == set(QUESTION_TYPES) == set(st["chance_accuracy"])
    for t in QUESTION_TYPES:
        k = st["blindfold"]["balanced"][t]["k"]
        assert st["chance_accuracy"][t] == pytest.approx(1 / k, abs=1e-4)
    assert main(["data", "stats", tiny]) == 0
    text = capsys.readouterr().out
    assert "blindfold" in text and "expert path length" in text
    assert "turns per forward" in text and "T-10: " in text and "within 0.3 m" in text
    # the expert's path shape and the spawn distances, recomputed from the stored paths
    ds = load_dataset(tiny)
    acts = np.concatenate([ds[s].questions["actions"][ds[s].selected] for s in SPLITS]).astype(int)
    n = np.concatenate([ds[s].questions["n_actions"][ds[s].selected] for s in SPLITS])
    f = sum(((a[:k] == 0).sum()) for a, k in zip(acts, n))
    t = sum((((a[:k] == 1) | (a[:k] == 2)).sum()) for a, k in zip(acts, n))
    runs = sum(sum(1 for i in range(k) if a[i] == 0 and (i == 0 or a[i - 1] != 0)) for a, k in zip(acts, n))
    ps = st["expert_path_shape"]
    assert ps["turns_per_forward"] == pytest.approx(t / f, abs=1e-3)
    assert ps["mean_forward_run"] == pytest.approx(f / runs, abs=1e-3)
    for k, lvl in enumerate(("T-10", "T-30", "T-50")):
        d0 = np.concatenate([ds[s].questions["spawn_d0"][ds[s].selected & ds[s].questions["spawn_valid"][:, k], k]
                             for s in SPLITS])
        r = st["spawn_d0"][lvl]
        assert r["n"] == len(d0) and r["q50"] == pytest.approx(np.median(d0), abs=1e-3)
        assert r["within_0.3m"] == pytest.approx((d0 <= 0.3).mean(), abs=1e-3)
    assert dataset_stats(tiny)["counts"]["train"]["questions"] == len(load_dataset(tiny)["train"])


def test_stats_json_is_the_whole_stdout_of_a_fresh_process(tiny):
    """A fresh interpreter imports MJX for the first time, which probes for its optional Warp backend
    and prints on stdout when it is absent: the command's stdout must still be one JSON document."""
    import subprocess

    from train_helpers import PYTHON, subprocess_env

    out = subprocess.run([PYTHON, "-m", "mindjax.cli", "data", "stats", tiny, "--json"], capture_output=True,
                         text=True, env=subprocess_env(), timeout=300)
    assert out.returncode == 0, out.stderr
    assert "warp" not in out.stdout
    assert json.loads(out.stdout)["expert_replay_success"] >= 0.99


def test_loader_batches(ds):
    loader = Loader(ds, "train", batch_size=16)
    traces = []

    @jax.jit
    def consume(batch):
        traces.append(1)
        return jnp.sum(batch.action_mask * batch.valid[:, None]), batch.scene.box_center.sum()

    seen = []
    shapes = None
    for batch in loader.epoch(jax.random.key(0)):
        s = jax.tree_util.tree_map(lambda x: x.shape, batch)
        shapes = shapes or s
        assert s == shapes
        consume(batch)
        seen += np.asarray(batch.index)[np.asarray(batch.valid)].tolist()
    assert len(traces) == 1, "one compile for every batch"
    assert sorted(seen) == sorted(loader.indices.tolist())
    b = next(loader.epoch(jax.random.key(0)))
    assert b.tokens.shape == (16, 16) and b.actions.shape == (16, ds.config.max_actions)
    assert b.scene.box_center.shape == (16, 128, 3) and b.scene.free.shape[0] == 16
    i = np.asarray(b.index)
    q = ds["train"].questions
    assert np.array_equal(np.asarray(b.answer), q["answer"][i])
    assert np.array_equal(np.asarray(b.action_mask).sum(1), q["n_actions"][i])
    assert np.array_equal(np.asarray(b.scene.n_boxes), ds["train"].scenes["n_boxes"][q["house"][i]])
    assert np.array_equal(loader.order(jax.random.key(0)), loader.order(jax.random.key(0)))
    assert not np.array_equal(loader.order(jax.random.key(0)), loader.order(jax.random.key(1)))


def test_balancing_off_keeps_the_pool(tmp_path):
    out = str(tmp_path / "off")
    m = generate(out, preset("tiny", n_houses=3, balance=False), seed=5, progress=False)
    ds = load_dataset(out)
    for s in SPLITS:
        recovery = int((ds[s].questions["recovers"] >= 0).sum())
        assert len(ds[s]) == len(ds[s].text) - recovery == m["counts"]["questions"][s]
    assert dataset_stats(ds)["balance"] is False
