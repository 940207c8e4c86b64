"""Resuming a stage: after a SIGKILL (through the CLI), after a finished shorter run (bc with its
curriculum), the NaN/inf guard, and the refusal of a run folder or checkpoint of another config."""

import json
import os
import signal
import subprocess
import time

import jax
import numpy as np
import pytest

import train_helpers as th
from mindjax.train.agent import Agent
from mindjax.train.checkpoint import CheckpointConfigError, Checkpoints, NonFiniteLossError
from mindjax.train.config import load_config
from mindjax.train.loop import camera_for, run_stage
from mindjax.train.registry import STAGE_DEFS
from mindjax.train.restore import stage_checkpoint_config, template_state
from mindjax.train.stage import StageContext

# the CLI's --config file: a JSON object of dotted overrides
VAE = {"agent.size": "small", "vae.batch_size": 4, "vae.checkpoint_every": 2, "vae.log_every": 1}
VAE_STEPS = 12  # 6 checkpoints: the kill (at the first >= 2) lands well inside the run


def _cli(*args):
    return [th.PYTHON, "-m", "mindjax.cli", *map(str, args)]


def _vae_cmd(tiny, run, cfg_file, steps=VAE_STEPS):
    return _cli("train", "vae", "--data", tiny, "--run", run, "--steps", steps, "--config", cfg_file, "--quiet")


@pytest.fixture(scope="module")
def vae_run(tiny, tmp_path_factory):
    """The uninterrupted reference: VAE_STEPS updates of vae in one go (in process)."""
    run = tmp_path_factory.mktemp("vae_ref") / "run"
    entry = run_stage("vae", tiny, str(run), load_config("mind", overrides=VAE), steps=VAE_STEPS, quiet=True)
    return str(run), entry


def _checkpoint_steps(folder):
    if not os.path.isdir(folder):
        return []
    return sorted(int(n) for n in os.listdir(folder) if n.isdigit())


def _no_timing(rec):
    return {k: v for k, v in rec.items() if k not in ("frames_per_s", "updates_per_s")}


def test_sigkill_then_the_same_command_ends_like_an_uninterrupted_run(tiny, tmp_path, vae_run):
    cfg_file = tmp_path / "cfg.json"
    cfg_file.write_text(json.dumps(VAE))
    run = tmp_path / "run"
    cmd = _vae_cmd(tiny, run, cfg_file)
    env = th.subprocess_env()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    ck = str(run / "checkpoints" / "vae")
    deadline = time.monotonic() + 240
    try:
        while not any(s >= 2 for s in _checkpoint_steps(ck)):
            assert proc.poll() is None, f"the run ended before it could be killed: {proc.communicate()}"
            assert time.monotonic() < deadline, "no checkpoint after 240 s"
            time.sleep(0.005)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    killed_at = _checkpoint_steps(ck)
    assert killed_at and max(killed_at) < VAE_STEPS, killed_at
    assert "vae" not in (th.summary(run) if (run / "summary.json").exists() else {}), "killed before the end"

    again = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    out = json.loads(again.stdout.strip().splitlines()[-1])
    ref_run, ref = vae_run
    assert out["final_step"] == VAE_STEPS
    assert out["params_sha256"] == ref["params_sha256"]
    entry = th.summary(run)["vae"]
    assert entry["params_sha256"] == ref["params_sha256"] and entry["resumed"] is True
    # every update logged exactly once, and the same values as the uninterrupted run
    recs = th.metrics(run, "vae")
    assert [r["step"] for r in recs] == list(range(1, VAE_STEPS + 1))
    assert [_no_timing(r) for r in recs] == [_no_timing(r) for r in th.metrics(ref_run, "vae")]


def _restore(run, stage, cfg, step, seed=0):
    ctx = StageContext(Agent(cfg.agent), cfg.stage(stage), camera_for(cfg.agent))
    template = template_state(STAGE_DEFS[stage], ctx, jax.random.key(0))
    with Checkpoints(os.path.join(run, "checkpoints", stage), stage_checkpoint_config(cfg, stage, seed)) as ck:
        return ck.restore(template, step)


def test_nan_guard_stops_before_saving(tiny, tmp_path):
    # Adam moves every weight by ~lr per update: after one update at lr 1e38 the VAE's activations
    # overflow, and the second update's loss is not finite
    ov = {**VAE, "vae.lr": 1e38, "vae.checkpoint_every": 1}
    cfg = load_config("mind", overrides=ov)
    run = str(tmp_path / "run")
    with pytest.raises(NonFiniteLossError) as err:
        run_stage("vae", tiny, run, cfg, steps=6, quiet=True)
    e = err.value
    assert e.step == 2 and e.term in ("kl", "loss", "recon")
    assert "step 2" in str(e) and repr(e.term) in str(e)
    # nothing of the bad update reached the disk: the latest checkpoint is the last good update
    with Checkpoints(os.path.join(run, "checkpoints", "vae"), {}) as ck:
        assert ck.all_steps() == [1]
    state = _restore(run, "vae", cfg, 1)
    assert int(state.step) == 1
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(state.params))
    assert [r["step"] for r in th.metrics(run, "vae")] == [1]
    assert not os.path.exists(os.path.join(run, "summary.json"))

    # the CLI reports it and exits non-zero
    cfg_file = tmp_path / "nan.json"
    cfg_file.write_text(json.dumps(ov))
    p = subprocess.run(_vae_cmd(tiny, tmp_path / "cli", cfg_file, steps=6), env=th.subprocess_env(),
                       capture_output=True, text=True, timeout=300)
    assert p.returncode != 0
    assert "step 2" in p.stderr and "not finite" in p.stderr, p.stderr[-2000:]


def test_nan_gradient_of_a_finite_loss_is_caught_before_saving(tiny, tmp_path, monkeypatch):
    """A loss whose value is finite but whose gradient is NaN (0 * sqrt(0): the classic case) turns
    every parameter NaN through Adam; the guard must stop at that update, not save it and stop at
    the next one with a NaN checkpoint on disk."""
    import dataclasses

    import jax.numpy as jnp

    from mindjax.train import loop, vae

    def loss(ctx, params, extra, data, key):
        total, terms, metrics = vae.loss(ctx, params, extra, data, key)
        return total + 0.0 * jnp.sqrt(0.0 * jnp.abs(params["vae"]["mu"]["bias"][0])), terms, metrics

    monkeypatch.setitem(loop.STAGE_DEFS, "vae", dataclasses.replace(vae.STAGE, loss=loss))
    run = str(tmp_path / "run")
    with pytest.raises(NonFiniteLossError, match=r"step 1: .*'grad_norm'") as err:
        run_stage("vae", tiny, run, load_config("mind", overrides={**VAE, "vae.checkpoint_every": 1}), steps=3,
                  quiet=True)
    assert (err.value.step, err.value.term) == (1, "grad_norm")
    with Checkpoints(os.path.join(run, "checkpoints", "vae"), {}) as ck:
        assert ck.all_steps() == []
    assert th.metrics(run, "vae") == []


def test_a_newly_named_loss_term_is_guarded_too(tiny, tmp_path, monkeypatch):
    """The guard checks every term a stage's loss returns, whatever its name: a term named nothing
    the loop knows, NaN while the total and the gradient stay finite, stops the first update."""
    import dataclasses

    import jax.numpy as jnp

    from mindjax.train import loop, vae

    def loss(ctx, params, extra, data, key):
        total, terms, metrics = vae.loss(ctx, params, extra, data, key)
        return total, {**terms, "surprise": jnp.float32(jnp.nan)}, metrics

    monkeypatch.setitem(loop.STAGE_DEFS, "vae", dataclasses.replace(vae.STAGE, loss=loss))
    run = str(tmp_path / "run")
    with pytest.raises(NonFiniteLossError, match=r"step 1: loss term 'surprise'") as err:
        run_stage("vae", tiny, run, load_config("mind", overrides={**VAE, "vae.checkpoint_every": 1}), steps=2,
                  quiet=True)
    assert (err.value.step, err.value.term) == (1, "surprise")
    with Checkpoints(os.path.join(run, "checkpoints", "vae"), {}) as ck:
        assert ck.all_steps() == []


def test_another_config_is_refused_naming_the_field(tiny, vae_run):
    run, ref = vae_run
    before = open(os.path.join(run, "metrics.jsonl")).read()
    # another agent: the run folder itself is refused
    with pytest.raises(CheckpointConfigError, match=r"agent\.vae\.latent_dim") as err:
        run_stage("vae", tiny, run, load_config("mind", overrides={**VAE, "agent.size": "paper"}), quiet=True)
    assert "agent.vae.latent_dim" in err.value.fields
    # the same agent, another field of the stage: its checkpoint is refused
    with pytest.raises(CheckpointConfigError, match=r"stage\.beta") as err:
        run_stage("vae", tiny, run, load_config("mind", overrides={**VAE, "vae.beta": 2.0}), quiet=True)
    assert err.value.fields == ["stage.beta"]
    with pytest.raises(CheckpointConfigError, match="seed") as err:
        run_stage("vae", tiny, run, load_config("mind", overrides=VAE), seed=1, quiet=True)
    assert err.value.fields == ["seed"]
    # the refusals left the run as it was
    assert open(os.path.join(run, "metrics.jsonl")).read() == before
    # and the same config again: the finished stage is reported as it ended
    again = run_stage("vae", tiny, run, load_config("mind", overrides=VAE), quiet=True, steps=VAE_STEPS)
    assert again["final_step"] == VAE_STEPS
    assert again["params_sha256"] == ref["params_sha256"] and again["final_losses"] == ref["final_losses"]


def test_bc_resumes_with_its_curriculum(tiny, mind_run, tmp_path):
    """steps is no part of a checkpoint's config: a longer run of a finished stage resumes it.
    4 then 8 updates equal 8 at once, the curriculum state (level, accuracy window) included."""
    cfg = th.run_config("mind", **th.BC_CURRICULUM)
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    first = run_stage("bc", tiny, a, cfg, steps=4, quiet=True, init_from=mind_run)
    assert first["curriculum_level"] == 15  # checks at 2 and 4
    resumed = run_stage("bc", tiny, a, cfg, steps=8, quiet=True, init_from=mind_run)
    straight = run_stage("bc", tiny, b, cfg, steps=8, quiet=True, init_from=mind_run)
    assert resumed["resumed"] is True and straight["resumed"] is False
    assert resumed["params_sha256"] == straight["params_sha256"]
    assert resumed["curriculum_level"] == straight["curriculum_level"] == 25
    ra, rb = th.metrics(a, "bc"), th.metrics(b, "bc")
    assert [r["step"] for r in ra] == list(range(1, 9))
    assert [_no_timing(r) for r in ra] == [_no_timing(r) for r in rb]
