"""`mindjax eval --imagery`: the world model's figures on held-out expert paths, each checked
against an independent computation on one question (the VAE by hand, the imagery stage's own
training loss, SciPy's normal density), written without overwriting; refused for a variant
with no world model."""

import json
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from mindjax.cli import EXIT_REFUSED, main
from mindjax.data import load_dataset
from mindjax.eval.evaluate import load_agent
from mindjax.eval.imagery import imagery_metrics
from mindjax.sim.camera import render
from mindjax.train.loop import camera_for

FIELDS = ("vae_recon_mse", "mean_frame_mse", "imagery_mse", "copy_mse", "imagery_nll", "copy_nll", "active_units")
AHEAD = 3


@pytest.fixture(scope="module")
def world(tiny, mind_run):
    agent, params, _ = load_agent(mind_run, models=("vae", "imagery"))
    ds = load_dataset(tiny)
    return agent, params, ds


def _copy(mind_run, tmp_path):
    run = str(tmp_path / "run")
    shutil.copytree(mind_run, run)
    return run


def _one_question(agent, params, ds):
    """Frames, codes and reconstructions of the first selected test question's path, by hand."""
    split = ds["test"]
    qi = int(np.flatnonzero(split.selected)[0])
    q = split.questions
    n = int(q["n_actions"][qi])
    from mindjax.data.storage import SCENE_FIELDS
    from mindjax.scenes.arrays import SceneArrays

    scene = SceneArrays(**{f: jnp.asarray(split.scenes[f][q["house"][qi]]) for f in SCENE_FIELDS})
    cam = camera_for(agent.config)
    frames = jax.jit(jax.vmap(lambda pose: render(scene, pose, cam).rgb))  # the camera, one pose at a time
    rgb = np.asarray(frames(jnp.asarray(q["expert_poses"][qi, :n + 1])))
    mu = np.asarray(jax.jit(agent.code)(params, jnp.asarray(rgb)))  # (jitted: one program, not op by op)
    recon = np.asarray(jax.jit(agent.mental_image)(params, jnp.asarray(mu)))
    return rgb, mu, recon, q["actions"][qi, :n].astype(np.int32), n


def test_figures_of_one_question_match_independent_computations(world):
    agent, params, ds = world
    r = imagery_metrics(agent, params, ds, split="test", ahead=AHEAD, questions=1)
    rgb, mu, recon, acts, n = _one_question(agent, params, ds)
    assert r["frames"] == n + 1 and r["imagery_steps"] == n - AHEAD + 1
    np.testing.assert_allclose(r["vae_recon_mse"], np.mean((recon - rgb) ** 2), rtol=1e-4)
    t = np.arange(n - AHEAD + 1)
    np.testing.assert_allclose(r["copy_mse"], np.mean((recon[t] - rgb[t + AHEAD]) ** 2), rtol=1e-4)
    copy_nll = -stats.norm.logpdf(mu[t + AHEAD], loc=mu[t], scale=1.0).mean()
    np.testing.assert_allclose(r["copy_nll"], copy_nll, rtol=1e-4)
    # the imagery stage's own loss over the whole path, masked to the steps with a target
    L = n
    ms = jnp.asarray(mu[:L])[:, None]
    targets = jnp.asarray(mu[np.minimum(np.arange(L) + AHEAD, n)])[:, None]
    mask = jnp.asarray(np.arange(L) + AHEAD <= n)[:, None]
    want = jax.jit(agent.imagery.loss)(params["imagery"], ms, jnp.asarray(acts)[:, None], targets, mask)
    np.testing.assert_allclose(r["imagery_nll"], float(want), rtol=1e-4)
    assert 0 <= r["active_units"] <= r["latent_dim"] == mu.shape[-1]
    assert r["active_units"] == int(np.sum(mu.var(axis=0) > 0.01))
    assert r["mean_frame_mse"] > 0 and r["imagery_mse"] > 0


def test_cli_writes_the_figures_without_overwriting(tiny, mind_run, tmp_path, capsys):
    run = _copy(mind_run, tmp_path)
    for k, name in ((1, "test-imagery"), (2, "test-imagery-2")):
        capsys.readouterr()
        assert main(["eval", "--run", run, "--split", "test", "--imagery", "--questions", "4", "--quiet"]) == 0
        out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert out["json"] == os.path.join(run, "eval", name + ".json")
        with open(out["json"]) as f:
            got = json.load(f)
        assert all(np.isfinite(got[f]) for f in FIELDS)
        assert got["questions"] == 4 and got["ahead"] == 5  # the run's imagery.ahead
        # spread over the split's houses, not its first four: its first and last question among them
        selected = np.flatnonzero(load_dataset(tiny)["test"].selected)
        ids = got["question_ids"]
        assert len(set(ids)) == 4 and ids[0] == selected[0] and ids[-1] == selected[-1]
        assert os.path.isfile(os.path.join(run, "eval", name + ".md"))
    assert "mean train frame" in open(os.path.join(run, "eval", "test-imagery.md")).read()


def test_a_run_without_a_finished_imagery_stage_is_refused_naming_it(mind_run, tmp_path, capsys):
    run = _copy(mind_run, tmp_path)
    with open(os.path.join(run, "summary.json")) as f:
        summary = json.load(f)
    del summary["imagery"]
    with open(os.path.join(run, "summary.json"), "w") as f:
        json.dump(summary, f)
    capsys.readouterr()
    assert main(["eval", "--run", run, "--split", "test", "--imagery", "--quiet"]) == EXIT_REFUSED
    err = capsys.readouterr().err
    assert "'imagery' parameters" in err and "mindjax train imagery" in err
    assert not os.path.exists(os.path.join(run, "eval", "test-imagery.json"))


def test_an_imagery_checkpoint_trained_against_another_vae_config_is_refused_naming_the_field(mind_run, tmp_path):
    run = _copy(mind_run, tmp_path)
    folder = os.path.join(run, "checkpoints", "imagery")
    for step in os.listdir(folder):
        meta = os.path.join(folder, step, "config", "metadata")
        if os.path.isfile(meta):
            with open(meta) as f:
                saved = json.load(f)
            saved["agent"]["vae"]["logvar_clip"] += 1.0
            with open(meta, "w") as f:
                json.dump(saved, f)
    load_agent(run, models=("vae",))  # the VAE itself still loads
    with pytest.raises(ValueError, match=r"agent\.vae\.logvar_clip"):
        load_agent(run, models=("vae", "imagery"))


def test_a_run_without_a_world_model_is_refused(world):
    import dataclasses

    from mindjax.train.agent import Agent

    agent, params, ds = world
    cfg = agent.config
    pacman = Agent(dataclasses.replace(cfg, variant="pacman", navigator=dataclasses.replace(cfg.navigator, use_mind=False)))
    with pytest.raises(ValueError, match="variant 'pacman' has no world model"):
        imagery_metrics(pacman, params, ds, questions=1)


def test_planner_stepped_figures_target_the_next_planner_step(world):
    """With imagery.stepping="planner" the figures pair each planner step of the expert path but the
    stop (the rule in words, NumPy) with the next one: copy figures by hand, the NLL as the imagery
    loss with the carry held between planner steps; `ahead` is refused for such a model."""
    import dataclasses

    from model_helpers import expert_plan_reference
    from mindjax.train.agent import Agent

    agent, params, ds = world
    cfg = agent.config
    planner = Agent(dataclasses.replace(cfg, imagery=dataclasses.replace(cfg.imagery, stepping="planner")))
    r = imagery_metrics(planner, params, ds, split="test", questions=1)
    rgb, mu, recon, acts, n = _one_question(planner, params, ds)
    plan = expert_plan_reference(acts[:, None], cfg.navigator.max_repeats)[0][:, 0]
    steps = np.flatnonzero(plan)
    now, future = steps[:-1], steps[1:]  # the last planner step is the stop
    assert acts[steps[-1]] == 3 and r["imagery_steps"] == len(now) and r["stepping"] == "planner"
    np.testing.assert_allclose(r["mean_ahead"], np.mean(future - now), rtol=1e-6)
    np.testing.assert_allclose(r["copy_mse"], np.mean((recon[now] - rgb[future]) ** 2), rtol=1e-4)
    np.testing.assert_allclose(r["copy_nll"], -stats.norm.logpdf(mu[future], loc=mu[now], scale=1.0).mean(), rtol=1e-4)
    nxt = np.full(n, n)
    nxt[now] = future
    targets = jnp.asarray(mu[np.minimum(nxt, n)])[:, None]
    mask = jnp.asarray(np.isin(np.arange(n), now))[:, None]
    want = jax.jit(planner.imagery.loss)(params["imagery"], jnp.asarray(mu[:n])[:, None], jnp.asarray(acts)[:, None],
                                         targets, mask, jnp.asarray(plan)[:, None])
    np.testing.assert_allclose(r["imagery_nll"], float(want), rtol=1e-4)
    with pytest.raises(ValueError, match="stepping='planner'"):
        imagery_metrics(planner, params, ds, ahead=5, questions=1)


def test_the_runs_stepping_decides_the_default_future(mind_run, tmp_path):
    """`trained_ahead` (the CLI's and the pictures' default) is the imagery stage's k for a per-action
    model and None for a planner-stepped one (read from the run's agent config); a per-action
    checkpoint loaded as planner-stepped is refused naming the field."""
    from mindjax.eval.imagery import trained_ahead

    run = _copy(mind_run, tmp_path)
    assert trained_ahead(run) == 5
    path = os.path.join(run, "config.json")
    with open(path) as f:
        cfg = json.load(f)
    cfg["agent"]["imagery"]["stepping"] = "planner"
    with open(path, "w") as f:
        json.dump(cfg, f)
    assert trained_ahead(run) is None
    with pytest.raises(ValueError, match=r"agent\.imagery\.stepping"):
        load_agent(run, models=("vae", "imagery"))
