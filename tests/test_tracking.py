"""Experiment tracking and the training command line: `--log tensorboard|wandb` write what
metrics.jsonl holds (read back with TensorBoard's own reader; W&B in its offline mode), train_stage's
callbacks see every logged step, pictures reach the writers as they are on disk, and `--set`
overrides the config or is refused naming the field, with nothing written.

Cost: two 3-update perception stages of the small agent on the tiny dataset (one compile, the
second from the persistent cache) and one recorded episode of the fixture run, about 60 s cold."""

import glob
import json
import os

import imageio.v3 as iio
import numpy as np
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from mindjax.cli import EXIT_REFUSED, main
from mindjax.train.loop import log_episode_pictures
from mindjax.train.tracking import Trackers, parse_trackers, scalars
from mindjax.viz import save_gif

TRAIN = ["train", "perception", "--size", "small", "--steps", "3", "--quiet", "--set", "perception.log_every=1",
         "--set", "perception.batch_size=2"]


def _events(logdir):
    acc = EventAccumulator(logdir, size_guidance={"images": 0, "scalars": 0})
    acc.Reload()
    return acc


def _jsonl(run, stage):
    with open(os.path.join(run, "metrics.jsonl")) as f:
        return [r for r in map(json.loads, f) if r["stage"] == stage]


def test_parse_trackers_names_what_is_wrong():
    assert parse_trackers("tensorboard") == ("jsonl", "tensorboard")
    assert parse_trackers(None) == ("jsonl",) and parse_trackers("jsonl,wandb,jsonl") == ("jsonl", "wandb")
    with pytest.raises(ValueError, match="unknown writer.*'tensorbord'"):
        parse_trackers("jsonl,tensorbord")
    assert scalars({"a": np.float32(1.5), "b": 2, "flag": True, "v": np.zeros(3), "s": "x"}) == {"a": 1.5, "b": 2.0}


def test_tensorboard_and_wandb_get_every_logged_scalar(tiny, tmp_path, monkeypatch):
    run = str(tmp_path / "tb")
    assert main(TRAIN + ["--data", tiny, "--run", run, "--log", "tensorboard", "--set", "perception.lr=0.002"]) == 0
    rows = _jsonl(run, "perception")
    assert [r["step"] for r in rows] == [1, 2, 3]
    with open(os.path.join(run, "config-perception.json")) as f:
        assert json.load(f)["config"]["lr"] == 0.002  # --set reached the stage's config
    acc = _events(os.path.join(run, "tensorboard", "perception"))
    logged = {k for r in rows for k, v in r.items() if k not in ("step", "stage") and isinstance(v, (int, float))}
    assert logged and {f"perception/{k}" for k in logged} <= set(acc.Tags()["scalars"])
    for k in logged:
        got = acc.Scalars(f"perception/{k}")
        assert [e.step for e in got] == [1, 2, 3]
        np.testing.assert_allclose([e.value for e in got], [r[k] for r in rows], rtol=1e-6)

    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    run = str(tmp_path / "wb")
    assert main(TRAIN + ["--data", tiny, "--run", run, "--log", "wandb"]) == 0
    files = glob.glob(os.path.join(run, "wandb", "offline-run-*", "run-*.wandb"))
    assert len(files) == 1, glob.glob(os.path.join(run, "wandb", "*"))
    with open(files[0], "rb") as f:
        blob = f.read()
    for k in logged | {"step"}:  # each metric's key is in the run's records
        assert f"perception/{k}".encode() in blob, k


def test_callbacks_see_what_metrics_jsonl_gets(tiny, tmp_path):
    from mindjax.train.config import load_config
    from mindjax.train.loop import run_stage

    seen = []
    cfg = load_config("mind", "small", {"perception.log_every": 1, "perception.batch_size": 2})
    run = str(tmp_path / "cb")
    run_stage("perception", tiny, run, cfg, steps=3, quiet=True, callbacks=[lambda step, m: seen.append((step, m))])
    rows = _jsonl(run, "perception")
    assert [s for s, _ in seen] == [r["step"] for r in rows] == [1, 2, 3]
    for (_, m), r in zip(seen, rows):
        assert {k: float(v) for k, v in m.items()} == pytest.approx({k: v for k, v in r.items() if k not in ("step", "stage")})


def test_set_is_refused_naming_the_field_and_writes_nothing(tiny, tmp_path, capsys):
    run = tmp_path / "refused"
    for bad, named in ((["--set", "perception.lrr=1e-3"], "perception.lrr"),
                       (["--set", "perception.lr=fast"], "perception.lr"),
                       (["--set", "perception.steps=1.5"], "perception.steps"),
                       (["--set", "agent.navigator.use_mind=1"], "agent.navigator.use_mind"),
                       (["--set", "perception.lr"], "KEY=VALUE"),
                       (["--log", "tensorbord"], "tensorbord")):
        capsys.readouterr()
        assert main(TRAIN + ["--data", tiny, "--run", str(run)] + bad) == EXIT_REFUSED, bad
        assert named in capsys.readouterr().err, bad
        assert not run.exists(), bad
    with pytest.raises(SystemExit) as e:  # a usage error is argparse's 2, not a refused run
        main(["train", "perception", "--data", tiny])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.startswith("mindjax ")


def test_pictures_reach_the_writers_as_written(mind_run, tmp_path):
    frames = np.random.default_rng(0).integers(0, 255, (4, 8, 8, 3), dtype=np.uint8)
    gif = save_gif(str(tmp_path / "g.gif"), frames)
    with Trackers(["tensorboard"], str(tmp_path), "bc") as track:
        track.image("still", frames[0], 5)
        track.gif("clip", gif, 5)
        res = log_episode_pictures(track, mind_run, "bc", 7, out_dir=str(tmp_path / "pics"), max_actions=10)
        with pytest.raises(ValueError, match="still2"):
            track.image("still2", frames.astype(np.float32)[0], 5)
    acc = _events(str(tmp_path / "tensorboard" / "bc"))
    (still,), (clip,) = acc.Images("bc/still"), acc.Images("bc/clip")
    assert still.step == clip.step == 5
    np.testing.assert_array_equal(iio.imread(still.encoded_image_string), frames[0])
    with open(gif, "rb") as f:
        assert clip.encoded_image_string == f.read()  # the GIF itself: TensorBoard animates it
    assert set(res["files"]) == {"mental_images", "gif", "topdown"}  # the fixture run is MIND's
    for name, path in res["files"].items():
        (ev,) = acc.Images(f"bc/{name}")
        assert ev.step == 7
        if path.endswith(".png"):
            np.testing.assert_array_equal(iio.imread(ev.encoded_image_string), iio.imread(path)[..., :3])
        else:
            with open(path, "rb") as f:
                assert ev.encoded_image_string == f.read()
