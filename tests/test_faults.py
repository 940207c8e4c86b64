"""Faults that lose nothing: a damaged checkpoint, a second writer, a --from of another dataset,
a dead generation worker, Ctrl-C. Each is reproduced as a user would meet it; what must hold is a
message naming what went wrong, no hang, no traceback on the screen and nothing lost."""

import glob
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import train_helpers as th
from mindjax.cli import EXIT_FAILED, EXIT_INTERRUPTED
from mindjax.data.generate import PARTIAL
from mindjax.train.checkpoint import (
    FILES, CheckpointConfigError, CheckpointDamagedError, Checkpoints, TrainState, params_sha256,
)
from mindjax.train.config import load_config
from mindjax.train.loop import _stop_at_update_boundary, build_stage, run_stage
from mindjax.train.restore import check_same_dataset
from mindjax.train.runs import LOCK, RunDir, RunLockedError


# ----------------------------------------------------------------------------- checkpoints

def _state(value: float) -> TrainState:
    params = {"w": jnp.full((300,), value), "b": jnp.arange(3.0) + value}
    return TrainState.create(params, optax.adam(1e-3), jax.random.key(int(value)))


def _truncate_arrays(step_dir):
    files = sorted(glob.glob(os.path.join(step_dir, "state", "**", "d", "*"), recursive=True))
    assert files, os.listdir(step_dir)
    for p in files:
        with open(p, "r+b") as f:
            f.truncate(os.path.getsize(p) // 2)
    return files


def _snapshot(folder):
    return {os.path.relpath(p, folder): open(p, "rb").read()
            for p in glob.glob(os.path.join(folder, "**", "*"), recursive=True) if os.path.isfile(p)}


def test_a_damaged_step_is_named_and_the_newest_intact_one_resumed(tmp_path, capsys):
    folder = str(tmp_path / "bc")
    with Checkpoints(folder, {"a": 1}, max_to_keep=3, writer=True) as ck:
        for step in (1, 2, 3):
            ck.save(_state(float(step)), step=step)
    assert all(os.path.isfile(os.path.join(folder, str(s), FILES)) for s in (1, 2, 3))
    _truncate_arrays(os.path.join(folder, "3"))
    os.remove(os.path.join(folder, "2", "state", "_METADATA"))
    damaged3, damaged2 = _snapshot(os.path.join(folder, "3")), _snapshot(os.path.join(folder, "2"))

    template = _state(0.0)
    with Checkpoints(folder, {"a": 1}, max_to_keep=3, writer=True) as ck:
        assert ck.damaged_files(1) == [] and ck.damaged_files(2) == ["state/_METADATA (missing)"]
        assert all("bytes)" in p for p in ck.damaged_files(3))
        state, step = ck.restore_latest(template, name="bc")
        assert step == 1 and params_sha256(state.params) == params_sha256(_state(1.0).params)
        assert ck.all_steps() == [1]
        ck.save(state.replace(step=jnp.int32(2)), step=2)  # training goes on from there
        assert ck.all_steps() == [1, 2]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "Traceback" not in "".join(err), err
    assert err[0].startswith("mindjax: bc checkpoint at step 3 is damaged (state/") and "bytes)" in err[0]
    assert err[0].endswith("resuming from step 1") and "3.damaged" in err[0]
    assert "step 2 is damaged (state/_METADATA (missing))" in err[1]
    # nothing deleted: the damaged steps are kept, byte for byte, beside the new ones
    assert _snapshot(os.path.join(folder, "3.damaged")) == damaged3
    assert _snapshot(os.path.join(folder, "2.damaged")) == damaged2


def test_no_intact_step_is_refused_naming_each_and_nothing_moves(tmp_path):
    folder = str(tmp_path / "vae")
    with Checkpoints(folder, {"a": 1}, max_to_keep=2, writer=True) as ck:
        ck.save(_state(1.0), step=1)
        ck.save(_state(2.0), step=2)
    _truncate_arrays(os.path.join(folder, "2"))
    with open(os.path.join(folder, "1", "config", "metadata"), "r+b") as f:  # one byte flipped, same size
        first = f.read(1)
        f.seek(0)
        f.write(bytes([first[0] ^ 1]))
    before = _snapshot(folder)
    with Checkpoints(folder, {"a": 1}, max_to_keep=2, writer=True) as ck:
        with pytest.raises(CheckpointDamagedError) as e:
            ck.restore_latest(_state(0.0), name="vae")
    msg = str(e.value)
    # the config item is read field by field, not hashed: one that no longer parses is unreadable
    assert folder in msg and "step 2: state/" in msg and "step 1: unreadable" in msg
    assert [s for s, _ in e.value.damaged] == [2, 1]
    assert _snapshot(folder) == before


def test_the_next_stage_names_a_damaged_finished_stage(tiny, mind_run, tmp_path):
    # a frozen model read from a finished stage whose checkpoint was damaged: refused, named, with the fix
    src = tmp_path / "src"
    shutil.copytree(mind_run, src)
    vae_steps = sorted(int(n) for n in os.listdir(src / "checkpoints" / "vae") if n.isdigit())
    _truncate_arrays(str(src / "checkpoints" / "vae" / str(vae_steps[-1])))
    with pytest.raises(CheckpointDamagedError) as e:
        build_stage("imagery", tiny, str(tmp_path / "run"), th.fixture_config(), init_from=str(src))
    msg = str(e.value)
    assert f"step {vae_steps[-1]}: state/" in msg and "the finished 'vae' stage's checkpoint is damaged" in msg
    assert "mindjax train vae" in msg


# ----------------------------------------------------------------------------- one writer

HOLD = """
import sys
from mindjax.train.runs import RunDir
run = RunDir.open(sys.argv[1], {"a": 1})
print("held", flush=True)
sys.stdin.readline()
run.close()
print("released", flush=True)
"""


def test_a_second_writer_is_refused_naming_the_holder(tmp_path):
    path = str(tmp_path / "run")
    holder = subprocess.Popen([sys.executable, "-c", HOLD, path], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True, env=th.subprocess_env())
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunLockedError) as e:
            RunDir.open(path, {"a": 1})
        assert f"pid {holder.pid}" in str(e.value) and path in str(e.value)
        holder.stdin.write("\n")
        holder.stdin.flush()
        assert holder.stdout.readline().strip() == "released"
    finally:
        holder.kill()
        holder.wait(timeout=30)
    first = RunDir.open(path, {"a": 1})  # free again; and re-entrant within one process
    second = RunDir.open(path, {"a": 1})
    assert first.resumed and second.resumed
    first.close()
    second.close()
    assert sorted(os.listdir(path)) == sorted(["config.json", LOCK])


def test_a_lock_holder_that_was_killed_frees_the_folder(tmp_path):
    path = str(tmp_path / "run")
    holder = subprocess.Popen([sys.executable, "-c", HOLD, path], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True, env=th.subprocess_env())
    assert holder.stdout.readline().strip() == "held"
    holder.kill()
    holder.wait(timeout=30)
    RunDir.open(path, {"a": 1}).close()


# ----------------------------------------------------------------------------- --from

def test_from_a_run_on_another_dataset_is_refused_unless_asked(ds, tiny, tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    (other / "config.json").write_text(json.dumps({"agent": {}, "dataset": {"fingerprint": "0" * 64,
                                                                            "preset": "small"}}))
    with pytest.raises(CheckpointConfigError) as e:
        check_same_dataset(str(other), ds)
    assert e.value.fields == ["dataset.fingerprint"] and "--from-other-dataset" in str(e.value)
    assert "'small'" in str(e.value) and "'tiny'" in str(e.value)
    run = tmp_path / "run"
    with pytest.raises(CheckpointConfigError):
        build_stage("imagery", tiny, str(run), th.fixture_config(), init_from=str(other))
    assert not run.exists()  # refused before the run folder is made
    # asked for: past the dataset check, to the next (this folder has no finished stages)
    from mindjax.train.restore import StageOrderError

    with pytest.raises(StageOrderError):
        build_stage("imagery", tiny, str(run), th.fixture_config(), init_from=str(other), from_other_dataset=True)


# ----------------------------------------------------------------------------- generation

def test_a_dead_generation_worker_stops_the_run_naming_its_house(tmp_path):
    out = tmp_path / "data"
    cmd = [th.PYTHON, "-m", "mindjax.cli", "data", "generate", "--preset", "tiny", "--seed", "3", "--workers", "2",
           "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, env=th.subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 180
        while not (markers := glob.glob(str(out / PARTIAL / "house_*.started"))):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no worker started a house in 180 s"
            time.sleep(0.05)
        marker = markers[0]
        house = int(os.path.basename(marker)[6:11])
        while not open(marker).read().strip():
            time.sleep(0.01)
        os.kill(int(open(marker).read()), signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=120)  # the bug was a hang here
    finally:
        proc.kill()
    assert proc.returncode == EXIT_FAILED, stderr[-2000:]
    assert "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1, stderr
    assert f"house {house}" in stderr or f"houses [{house}" in stderr or f", {house}" in stderr, stderr
    assert "run the same command again to resume" in stderr
    assert (out / PARTIAL / "job.json").is_file()  # what is finished stays for the resume


# ----------------------------------------------------------------------------- Ctrl-C

@pytest.mark.skipif(threading.current_thread() is not threading.main_thread(), reason="signals need the main thread")
def test_ctrl_c_asks_once_and_stops_at_once_the_second_time():
    before = signal.getsignal(signal.SIGINT)
    with _stop_at_update_boundary(quiet=True) as asked:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
        assert asked["stop"]
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)
    assert signal.getsignal(signal.SIGINT) is before


VAE = {"agent.size": "small", "vae.batch_size": 4, "vae.checkpoint_every": 100, "vae.log_every": 1}
VAE_STEPS = 40


def test_ctrl_c_during_train_checkpoints_that_update_and_resumes_exactly(tiny, tmp_path):
    cfg_file = tmp_path / "cfg.json"
    cfg_file.write_text(json.dumps(VAE))
    run = tmp_path / "run"
    cmd = [th.PYTHON, "-m", "mindjax.cli", "train", "vae", "--data", tiny, "--run", str(run), "--steps",
           str(VAE_STEPS), "--config", str(cfg_file), "--quiet"]
    proc = subprocess.Popen(cmd, env=th.subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while not (run / "metrics.jsonl").exists() or len(th.metrics(run, "vae")) < 2:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no update logged in 240 s"
            time.sleep(0.01)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == EXIT_INTERRUPTED, stderr[-2000:]
    lines = stderr.strip().splitlines()
    assert "Traceback" not in stderr and len(lines) == 1, stderr
    # "mindjax train: interrupted: stage 'vae' stopped at update N of 40, its checkpoint saved in ...; run the same ..."
    assert lines[0].startswith("mindjax train: interrupted: stage 'vae' stopped at update "), lines
    assert lines[0].endswith("run the same command to resume")
    stopped = int(lines[0].split("stopped at update ")[1].split()[0])
    assert 2 <= stopped < VAE_STEPS
    ck = run / "checkpoints" / "vae"
    # checkpoint_every is past the budget: the only checkpoint is the one Ctrl-C wrote
    assert sorted(n for n in os.listdir(ck) if not n.startswith(".")) == [str(stopped)], os.listdir(ck)
    assert not glob.glob(str(run / "**" / "*tmp*"), recursive=True)
    assert [r["step"] for r in th.metrics(run, "vae")] == list(range(1, stopped + 1))
    # the same run resumed in process ends where an uninterrupted one does
    cfg = load_config("mind", overrides=VAE)
    resumed = run_stage("vae", tiny, str(run), cfg, steps=VAE_STEPS, quiet=True)
    straight = run_stage("vae", tiny, str(tmp_path / "straight"), cfg, steps=VAE_STEPS, quiet=True)
    assert resumed["params_sha256"] == straight["params_sha256"] and resumed["resumed"] is True
    assert np.array_equal([r["step"] for r in th.metrics(run, "vae")], np.arange(1, VAE_STEPS + 1))
