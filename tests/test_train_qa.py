"""The qa stage: frozen inputs computed once give the same training as rendering every update (bc
and imagery too);
early stopping on val keeps the best parameters as the stage's result; the answerer trained by the
fixture run looks at the frames (it beats itself with frames shuffled across questions, on val)."""

import json
import os

import jax
import numpy as np
import pytest

import train_helpers as th
from mindjax.data import load_dataset
from mindjax.train import loop
from mindjax.train.agent import Agent
from mindjax.train.batches import BatchSampler
from mindjax.train.registry import STAGE_DEFS
from mindjax.train.stage import StageContext
from mindjax.train.checkpoint import params_sha256
from mindjax.train.loop import run_stage
from mindjax.train.restore import frozen_params, load_stage_params, template_state


def _qa_params(run, cfg):
    return load_stage_params([str(run)], "qa", cfg, loop.camera_for(cfg.agent), ("qa",))["qa"]


@pytest.mark.parametrize("stage, extra", [("qa", {}), ("qa", {"qa.recovery_share": 0.5}), ("bc", {}),
                                          ("imagery", {})], ids=["qa", "qa-recovery", "bc", "imagery"])
def test_cached_frozen_inputs_train_like_rendering(tiny, mind_run, tmp_path, stage, extra):
    from mindjax.train import cache as cache_lib

    st = STAGE_DEFS[stage]
    params, built = {}, []
    real_build = cache_lib.build_cache

    def counting(*a, **k):
        built.append(a[0].name)
        return real_build(*a, **k)

    for cache in (True, False):
        cfg = th.run_config("mind", **{f"{stage}.cache": cache, **extra})
        run = tmp_path / str(cache)
        loop.build_cache = counting
        try:
            entry = run_stage(stage, tiny, str(run), cfg, steps=4, quiet=True, init_from=mind_run)
            if cache:  # the same command again: the stage has finished, so no update runs and no cache is built
                n_built = len(built)
                assert run_stage(stage, tiny, str(run), cfg, steps=4, quiet=True, init_from=mind_run) == entry
                assert len(built) == n_built
        finally:
            loop.build_cache = real_build
        params[cache] = load_stage_params([str(run)], stage, cfg, loop.camera_for(cfg.agent), st.trains)
    assert built and set(built) == {stage}  # the cached run built its cache, the other did not
    a, b = jax.tree.leaves(params[True]), jax.tree.leaves(params[False])
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5)
    # and they moved: four updates change the parameters
    ctx = StageContext(Agent(cfg.agent), cfg.stage(stage), loop.camera_for(cfg.agent))
    start = (load_stage_params([mind_run], st.init_from, cfg, ctx.camera, st.trains) if st.init_from
             else template_state(st, ctx, jax.random.fold_in(jax.random.key(0), loop.INIT_STREAM)).params)
    assert params_sha256(jax.device_get(params[True])) != params_sha256(jax.device_get(start))


def test_answered_poses_are_a_question_s_last_frames_and_a_recovery_s_first():
    from mindjax.train.qa import answered_poses

    n = np.array([7, 3, 7, 2, 0])
    recovery = np.array([False, False, True, True, False])
    want = np.array([[2, 3, 4, 5, 6],  # a question: the 5 poses before its stop
                     [-1, -1, 0, 1, 2],  # a path shorter than 5: masked before its start
                     [0, 1, 2, 3, 4],  # a recovery demonstration: its first 5 poses
                     [0, 1, -1, -1, -1],  # ... only those before its end
                     [-1, -1, -1, -1, -1]])
    np.testing.assert_array_equal(answered_poses(n, recovery, 5), want)
    np.testing.assert_array_equal(np.asarray(answered_poses(n, recovery, 5, xp=jax.numpy)), want)


def test_recovery_rows_are_answered_from_the_frames_at_their_start(tiny, mind_run):
    """With qa.recovery_share, an epoch holds recovery demonstrations, and the cached features of one
    are the perception features of the frames rendered at the first poses of its own path."""
    from mindjax.sim.camera import render
    from mindjax.train.cache import build_cache

    cfg = th.run_config("mind", **{"qa.recovery_share": 0.5})
    ds = load_dataset(tiny)
    ctx = StageContext(Agent(cfg.agent), cfg.stage("qa"), loop.camera_for(cfg.agent))
    data = BatchSampler(ds, batch_size=4, seed=0, recovery=0.5)
    q = ds["train"].questions
    rec = data.recovery
    assert len(rec) and (q["recovers"][rec] >= 0).all()
    frozen = load_stage_params([mind_run], "perception", cfg, ctx.camera, ("perception",))
    cache = build_cache(STAGE_DEFS["qa"], ctx, frozen, data)
    row = int(rec[0])
    got = cache.gather(np.array([row]))["feats"][0]  # (N, F)
    N = cfg.agent.qa.num_frames
    house = q["house"][row]
    from mindjax.data.storage import SCENE_FIELDS
    from mindjax.scenes.arrays import SceneArrays

    scene = SceneArrays(**{f: jax.numpy.asarray(ds["train"].scenes[f][house]) for f in SCENE_FIELDS})
    n = int(q["n_actions"][row])
    rgb = jax.vmap(lambda p: render(scene, p, ctx.camera).rgb)(jax.numpy.asarray(q["expert_poses"][row, :N]))
    want = np.asarray(ctx.agent.features(frozen, rgb))
    k = min(N, n)
    np.testing.assert_allclose(np.asarray(got)[:k], want[:k], rtol=1e-4, atol=1e-5)
    # and a batch marks it: the flag the stage's prepare reads
    idx = np.array([row, int(data.questions[0])])
    assert data.loader.batch(idx).recovery.tolist() == [True, False]


def test_early_stopping_keeps_the_best_val_parameters(tiny, mind_run, tmp_path, monkeypatch):
    scores = iter([0.10, 0.30, 0.20, 0.25, 0.29, 0.5, 0.9])
    seen = []

    def scripted(stage, ctx, params, frozen, extra, batches):
        assert batches.split_name == "val"
        seen.append(params_sha256(jax.device_get(params)))
        return next(scores)

    monkeypatch.setattr(loop, "validation_score", scripted)
    cfg = th.run_config("mind", **{"qa.val_every": 2, "qa.patience": 3})
    run = tmp_path / "early"
    entry = run_stage("qa", tiny, str(run), cfg, steps=40, quiet=True, init_from=mind_run)
    # checks at updates 2, 4, 6, 8, 10: best 0.30 at update 4, then three checks without a better score
    assert len(seen) == 5
    assert entry["final_step"] == 10 and entry["stopped_early"] is True
    assert entry["val_best"] == pytest.approx(0.30) and entry["val_best_step"] == 4
    # the stage's result (what later stages and evaluation load) is the parameters scored at update 4
    assert params_sha256({"qa": jax.device_get(_qa_params(run, cfg))}) == seen[1] == entry["params_sha256"]
    recs = th.metrics(run, "qa")
    assert [r["step"] for r in recs] == list(range(1, 11))
    assert recs[-1]["val_best"] == pytest.approx(0.30) and recs[-1]["val_stopped"] == 1.0
    # started again, a stopped stage stays stopped: no more updates, the same result
    again = run_stage("qa", tiny, str(run), cfg, steps=40, quiet=True, init_from=mind_run)
    assert again["params_sha256"] == entry["params_sha256"] and again["final_step"] == 10
    assert len(seen) == 5


def test_fixture_answerer_looks_at_the_frames_on_val(tiny, mind_run):
    """The fixture run's answerer, on held-out val questions behind the expert's final frames, does
    better with each question's own frames than with frames shuffled across questions."""
    from mindjax.train.stage import StageBatch

    ds = load_dataset(tiny)
    cfg = th.run_config("mind")
    st = STAGE_DEFS["qa"]
    ctx = StageContext(Agent(cfg.agent), cfg.qa, loop.camera_for(cfg.agent))
    frozen = frozen_params(st, cfg, ctx.camera, mind_run, None)
    qa_params = _qa_params(mind_run, cfg)
    data = BatchSampler(ds, 64, 0, split="val")
    batch = data.loader.batch(data.loader.indices)
    inputs = jax.jit(lambda f, b: st.prepare(ctx, f, None, StageBatch(b), jax.random.key(0)))(frozen, batch)
    answer = jax.jit(lambda p, f, m: ctx.agent.qa.answer(p, f, m, batch.tokens, batch.token_mask))
    right = np.asarray(batch.answer)
    own = np.mean(np.argmax(answer(qa_params, inputs.feats, inputs.mask), -1) == right)
    perm = np.random.default_rng(0).permutation(len(right))
    shuffled = np.mean(np.argmax(answer(qa_params, inputs.feats[perm], inputs.mask[perm]), -1) == right)
    assert own > shuffled + 0.05, (own, shuffled)


def test_a_run_of_the_old_perception_layout_is_refused_naming_the_field(tiny, tmp_path, capsys):
    """A run folder written when PerceptionConfig still had `feature_dim` (the Dense layer after the
    map that nothing trained): training on it and evaluating it are refused, naming the field, and
    nothing in it is written."""
    import glob

    from mindjax.cli import EXIT_REFUSED, main

    run = tmp_path / "old"
    cfg = th.run_config("mind")
    for stage in ("perception", "qa"):
        run_stage(stage, tiny, str(run), cfg, steps=1, quiet=True)
    for path in [str(run / "config.json")] + glob.glob(str(run / "checkpoints" / "*" / "*" / "config" / "metadata")):
        with open(path) as f:
            d = json.load(f)
        d["agent"]["perception"]["feature_dim"] = 32
        with open(path, "w") as f:
            json.dump(d, f)

    def snapshot():
        out = {}
        for root, _, files in os.walk(run):
            for name in files:
                with open(os.path.join(root, name), "rb") as fh:
                    out[os.path.join(root, name)] = fh.read()
        return out

    before = snapshot()
    with pytest.raises(ValueError, match="feature_dim"):
        run_stage("qa", tiny, str(run), cfg, steps=2, quiet=True)
    capsys.readouterr()
    assert main(["train", "qa", "--data", tiny, "--run", str(run), "--quiet"]) == EXIT_REFUSED
    assert "feature_dim" in capsys.readouterr().err
    assert main(["eval", "--run", str(run), "--driver", "expert", "--limit", "2", "--quiet"]) == EXIT_REFUSED
    assert "feature_dim" in capsys.readouterr().err
    assert snapshot() == before
