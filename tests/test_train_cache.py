"""The frozen-input cache on disk (mindjax.train.cache): a file is read only under its own key and
contents; a damaged or foreign file is refused by name, kept aside and rebuilt; new frozen
parameters build a new cache. (That a cached stage trains like a rendering one: test_train_qa.py.)"""

import os
import shutil

import jax
import numpy as np
import pytest

import train_helpers as th
from mindjax.data import load_dataset
from mindjax.train import cache as cache_lib
from mindjax.train import loop
from mindjax.train.agent import Agent
from mindjax.train.batches import BatchSampler
from mindjax.train.registry import STAGE_DEFS
from mindjax.train.restore import frozen_params
from mindjax.train.stage import StageContext


@pytest.fixture(scope="module")
def qa_parts(tiny, mind_run):
    cfg = th.run_config("mind")
    stage = STAGE_DEFS["qa"]
    camera = loop.camera_for(cfg.agent)
    ds = load_dataset(tiny)
    ctx = StageContext(Agent(cfg.agent), cfg.stage("qa"), camera, path_length=int(ds.config.max_actions))
    frozen = frozen_params(stage, cfg, camera, mind_run, None)
    data = BatchSampler(ds, 4, 0, split="val")
    return stage, ctx, frozen, data


def _build(parts, directory, builds):
    """build_cache with the process's memory cache emptied, counting real builds."""
    stage, ctx, frozen, data = parts
    cache_lib._BUILT.clear()
    real = cache_lib._build

    def counting(*a, **k):
        builds.append(1)
        return real(*a, **k)

    cache_lib._build = counting
    try:
        return cache_lib.build_cache(stage, ctx, frozen, data, directory=None if directory is None else str(directory))
    finally:
        cache_lib._build = real


def _same(a, b):
    np.testing.assert_array_equal(a.table, b.table)
    assert sorted(a.rows) == sorted(b.rows)
    for k in a.rows:
        np.testing.assert_array_equal(a.rows[k], b.rows[k])


def test_a_cache_file_is_read_back_under_its_key(qa_parts, tmp_path):
    builds = []
    first = _build(qa_parts, tmp_path, builds)
    files = os.listdir(tmp_path)
    assert len(files) == 1 and files[0].startswith("qa-val-") and files[0].endswith(".npz")
    again = _build(qa_parts, tmp_path, builds)
    assert len(builds) == 1  # the second call read the file
    _same(first, again)
    assert first.rows["feats"].std() > 0  # real features, not zeros


def test_new_frozen_parameters_build_a_new_cache(qa_parts, tmp_path):
    stage, ctx, frozen, data = qa_parts
    builds = []
    first = _build(qa_parts, tmp_path, builds)
    moved = jax.tree.map(lambda x: x * 1.01, frozen)
    other = _build((stage, ctx, moved, data), tmp_path, builds)
    assert len(builds) == 2 and len(os.listdir(tmp_path)) == 2
    assert not np.allclose(first.rows["feats"], other.rows["feats"])


@pytest.mark.parametrize("harm", ["truncated", "flipped", "foreign"])
def test_a_damaged_or_foreign_file_is_refused_by_name_and_rebuilt(qa_parts, tmp_path, capsys, harm):
    stage, ctx, frozen, data = qa_parts
    builds = []
    good = _build(qa_parts, tmp_path, builds)
    (name,) = os.listdir(tmp_path)
    path = tmp_path / name
    if harm == "truncated":
        raw = path.read_bytes()
        path.write_bytes(raw[: len(raw) // 2])
        reason = "cannot be read"
    elif harm == "flipped":  # one feature value changed inside the (uncompressed) archive
        z = dict(np.load(path))
        z["row_feats"] = z["row_feats"].copy()
        z["row_feats"].flat[7] += 1.0
        with open(path, "wb") as f:
            np.savez(f, **z)
        reason = "damaged"
    else:  # another key's file under this name: the val cache of other frozen parameters
        other_dir = tmp_path / "other"
        _build((stage, ctx, jax.tree.map(lambda x: x * 1.01, frozen), data), other_dir, builds)
        (other,) = os.listdir(other_dir)
        shutil.copy(other_dir / other, path)
        shutil.rmtree(other_dir)
        reason = "another key"
    harmed = path.read_bytes()
    capsys.readouterr()
    rebuilt = _build(qa_parts, tmp_path, builds)
    err = capsys.readouterr().err
    assert str(path) in err and reason in err and "refused" in err
    assert builds[-1:] == [1] and len(builds) == (3 if harm == "foreign" else 2)  # built again
    _same(good, rebuilt)
    # the refused file is kept aside, byte for byte; the new one is read back from now on
    assert (tmp_path / f"{name}.rejected").read_bytes() == harmed
    n = len(builds)
    _same(good, _build(qa_parts, tmp_path, builds))
    assert len(builds) == n


def test_dagger_reads_the_cache_bc_built_in_the_process(tiny, mind_run):
    """The in-memory cache is keyed by what its rows are a function of: dagger (bc's poses and frame
    function) gets the cache bc built, unchanged when a model the frames do not read (the answerer)
    changes, and rebuilt when one they read (the perception CNN) does."""
    cfg = th.run_config("mind")
    camera = loop.camera_for(cfg.agent)
    ds = load_dataset(tiny)
    data = BatchSampler(ds, 4, 0, split="val")
    parts = {}
    for name in ("bc", "dagger"):
        stage = STAGE_DEFS[name]
        ctx = StageContext(Agent(cfg.agent), cfg.stage(name), camera, path_length=int(ds.config.max_actions))
        parts[name] = (stage, ctx, frozen_params(stage, cfg, camera, mind_run, None))
    assert "qa" in parts["dagger"][2] and "qa" not in parts["bc"][2]
    builds = []
    first = _build((*parts["bc"], data), None, builds)
    real = cache_lib._build
    cache_lib._build = lambda *a, **k: (builds.append(1), real(*a, **k))[1]
    try:
        stage, ctx, frozen = parts["dagger"]
        assert cache_lib.build_cache(stage, ctx, frozen, data) is first
        other_qa = {**frozen, "qa": jax.tree.map(lambda x: x + 1.0, frozen["qa"])}
        assert cache_lib.build_cache(stage, ctx, other_qa, data) is first
        assert len(builds) == 1
        other_cnn = {**frozen, "perception": jax.tree.map(lambda x: x * 1.01, frozen["perception"])}
        assert cache_lib.build_cache(stage, ctx, other_cnn, data) is not first
        assert len(builds) == 2
    finally:
        cache_lib._build = real
        cache_lib._BUILT.clear()


def test_navigators_that_differ_only_in_their_own_config_share_one_cache(qa_parts, tmp_path):
    """No frame function reads the navigator's config or its question encoder's: a navigator with
    another planner size or auxiliary heads reads the cache (in memory and on disk) that another
    built; a change in what the frames are a function of (the answerer's frame count) builds anew."""
    import dataclasses

    stage, ctx, frozen, data = qa_parts
    cfg = ctx.agent.config
    builds = []
    first = _build(qa_parts, tmp_path, builds)
    nav = dataclasses.replace(cfg.navigator, hidden=cfg.navigator.hidden + cfg.imagery.hidden, aux_heads=("progress",))
    other_nav = dataclasses.replace(ctx, agent=Agent(dataclasses.replace(cfg, navigator=nav)))
    assert cache_lib.disk_key(stage, other_nav, data, "sha") == cache_lib.disk_key(stage, ctx, data, "sha")
    assert cache_lib.build_cache(stage, other_nav, frozen, data) is first  # the process's memory
    _same(first, _build((stage, other_nav, frozen, data), tmp_path, builds))  # the file
    assert len(builds) == 1 and len(os.listdir(tmp_path)) == 1
    qa = dataclasses.replace(cfg.qa, num_frames=cfg.qa.num_frames - 1)
    other_qa = dataclasses.replace(ctx, agent=Agent(dataclasses.replace(cfg, qa=qa)))
    assert cache_lib.disk_key(stage, other_qa, data, "sha") != cache_lib.disk_key(stage, ctx, data, "sha")
    assert cache_lib.build_cache(stage, other_qa, frozen, data) is not first
    cache_lib._BUILT.clear()
