"""Depth as an input channel (`PerceptionConfig.depth_input`): the agent's view of a frame carries
its depth only with the option, a perception update with it trains every parameter, the frozen-input
caches key on it, and a depth run and an RGB run refuse each other's models naming the field."""

import dataclasses
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import train_helpers as th
from mindjax.eval.evaluate import load_agent
from mindjax.sim.camera import Frame
from mindjax.train import cache
from mindjax.train.agent import Agent, AgentConfig
from mindjax.train.checkpoint import CheckpointConfigError
from mindjax.train.loop import build_stage, camera_for, run_stage
from mindjax.train.registry import STAGE_DEFS
from mindjax.train.restore import load_stage_params
from mindjax.train.stage import StageContext

DEPTH = {"agent.perception.depth_input": True}
FIELD = "agent.perception.depth_input"


def _agent(depth_input: bool) -> Agent:
    cfg = AgentConfig.create("mind", size="small", vocab_size=20, num_answers=7, max_len=6)
    return Agent(dataclasses.replace(cfg, perception=dataclasses.replace(cfg.perception, depth_input=depth_input)))


def _frames(depth):
    """Two frames of one RGB image (2, 64, 64, ...) and the depths (2, 64, 64) metres given."""
    rgb = jax.random.uniform(jax.random.key(0), (64, 64, 3))
    return Frame(rgb=jnp.stack([rgb, rgb]), depth=jnp.asarray(depth, jnp.float32),
                 segmentation=jnp.zeros((2, 64, 64), jnp.int32))


@pytest.mark.parametrize("depth_input", [False, True])
def test_features_change_with_depth_only_under_the_option(depth_input):
    agent = _agent(depth_input)
    params = agent.init(jax.random.key(1), ("perception", "vae"))
    near = jnp.full((64, 64), 1.5)
    frames = _frames(jnp.stack([near, near + jax.random.uniform(jax.random.key(2), (64, 64), maxval=6.0)]))
    view = agent.view(frames)
    assert view.shape == (2, 64, 64, 4 if depth_input else 3)
    np.testing.assert_array_equal(view[..., :3], frames.rgb)
    feats = np.asarray(jax.jit(agent.features)(params, view))
    if depth_input:
        np.testing.assert_allclose(view[0, ..., 3], 0.15)  # depth / depth_scale (10 m)
        assert np.abs(feats[0] - feats[1]).max() > 1e-4
    else:
        np.testing.assert_array_equal(feats[0], feats[1])
    # the VAE (MIND's mental images) reads the RGB only, with or without the option
    codes = np.asarray(jax.jit(agent.code)(params, view))
    np.testing.assert_array_equal(codes[0], codes[1])


def test_depth_channel_is_clipped_to_the_unit_interval():
    view = _agent(True).view(_frames(jnp.stack([jnp.full((64, 64), 25.0), jnp.zeros((64, 64))])))
    assert float(view[0, ..., 3].min()) == 1.0 and float(view[1, ..., 3].max()) == 0.0


def test_an_rgb_frame_is_refused_by_a_depth_perception():
    agent = _agent(True)
    params = agent.init(jax.random.key(1), ("perception",))
    with pytest.raises(ValueError, match=r"depth_input=True \(4 channels\)"):
        agent.features(params, jnp.zeros((1, 64, 64, 3)))


def test_a_depth_input_perception_update_moves_every_parameter(tiny, tmp_path):
    # the stage's own jitted update, as run_stage builds it; its first Adam step moves a parameter
    # exactly where the gradient is not zero (tests/test_train_gradients.py)
    cfg = th.run_config("mind", **DEPTH)
    with build_stage("perception", tiny, str(tmp_path / "run"), cfg) as built:
        state = built.state
        before = jax.device_get(state.params)
        after, terms, _ = built.update(state, built.frozen, built.dp.shard(built.batches.batch_at(0)))
    after = jax.device_get(after.params)
    assert before["perception"]["enc_conv0"]["kernel"].shape[2] == 4  # RGB + depth in
    moved = jax.tree_util.tree_map(lambda a, b: bool(np.any(a != b)), before, after)
    dead = [jax.tree_util.keystr(p) for p, m in jax.tree_util.tree_leaves_with_path(moved) if not m]
    assert not dead, f"parameters with an all-zero gradient: {dead}"
    # and the first convolution learns from every input channel, the depth one included
    k0 = [p["perception"]["enc_conv0"]["kernel"] for p in (before, after)]
    assert np.all(np.any(k0[0] != k0[1], axis=(0, 1, 3))), "an input channel of enc_conv0 gets no gradient"
    assert np.isfinite(float(terms["loss"]))


def test_frozen_input_caches_key_on_the_option():
    data = types.SimpleNamespace(split_name="train", dataset_fingerprint="f",
                                 loader=types.SimpleNamespace(indices=np.arange(3)))
    paths = set()
    for depth_input in (False, True):
        agent = _agent(depth_input)
        ctx = StageContext(agent, STAGE_DEFS["qa"].config(), camera_for(agent.config))
        key = cache.disk_key(STAGE_DEFS["qa"], ctx, data, "sha")
        assert key["agent"]["perception"]["depth_input"] is depth_input
        paths.add(cache.cache_path("/c", key))
    assert len(paths) == 2


def test_a_depth_run_and_an_rgb_run_refuse_each_other(tiny, tmp_path):
    configs = {"depth": th.run_config("mind", **DEPTH), "rgb": th.run_config("mind")}
    runs = {name: str(tmp_path / name) for name in configs}
    for name, cfg in configs.items():
        run_stage("perception", tiny, runs[name], cfg, steps=1, quiet=True)
    # `mindjax eval --run` reads the run's own config: the depth run's agent sees depth
    agent, params, _ = load_agent(runs["depth"], models=("perception",))
    assert agent.config.perception.depth_input and params["perception"]["enc_conv0"]["kernel"].shape[2] == 4
    for ours, theirs in (("rgb", "depth"), ("depth", "rgb")):
        cfg = configs[ours]
        # the other's run folder, and its checkpoint read as frozen models (--from)
        with pytest.raises(CheckpointConfigError, match=FIELD) as err:
            run_stage("perception", tiny, runs[theirs], cfg, steps=1, quiet=True)
        assert err.value.fields == [FIELD]
        with pytest.raises(CheckpointConfigError, match=FIELD) as err:
            load_stage_params([runs[theirs]], "perception", cfg, camera_for(cfg.agent), ("perception",))
        assert err.value.fields == [FIELD]


def test_a_depth_agent_walks_the_env_in_both_evaluation_loops(ds):
    # the env's frames reach a depth agent through Agent.view in the streamed loop
    # (mindjax.eval.stream) and in the lockstep one (mindjax.train.episodes, the RL stages' rollout):
    # both run and end each episode alike
    from mindjax.eval.evaluate import evaluate

    agent = _agent(True)
    params = agent.init(jax.random.key(3))
    kw = dict(max_actions=8, batch_size=2, driver="agent", levels=(0,), limit=3)
    streamed = evaluate(agent, params, ds, "test", stream=True, **kw)
    lockstep = evaluate(agent, params, ds, "test", stream=False, **kw)
    for a, b in zip(streamed["episodes"], lockstep["episodes"]):
        assert a["question"] == b["question"]
        assert a["d_T"] == pytest.approx(b["d_T"], abs=1e-4) and a["episode_length"] == b["episode_length"]


def test_a_depth_agent_s_cached_frozen_inputs_are_its_rendered_ones(ds):
    # bc's frozen inputs (perception features of the view, VAE codes of its RGB) along the expert
    # paths: read from the cache (mindjax.train.cache) or rendered at the update, the same numbers
    from mindjax.train import bc
    from mindjax.train.batches import BatchSampler
    from mindjax.train.stage import frames_at

    agent = _agent(True)
    params = agent.init(jax.random.key(4), ("perception", "vae"))
    ctx = StageContext(agent, bc.BCStageConfig(window=6), camera_for(agent.config),
                       path_length=int(ds.config.max_actions))
    data = BatchSampler(ds, 4, 0, split="val", questions=4)
    data.cache = cache.build_cache(bc.STAGE, ctx, params, data)
    batch = data.batch_at(0)
    start = jnp.zeros(4, jnp.int32)
    cached = frames_at(ctx, bc.STAGE, params, batch, start, 6)
    rendered = jax.jit(lambda p, b: frames_at(ctx, bc.STAGE, p, b, start, 6))(params, batch._replace(cache=None))
    assert set(cached) == {"feats", "codes"}
    for k in cached:
        np.testing.assert_allclose(cached[k], rendered[k], rtol=1e-4, atol=1e-5)
