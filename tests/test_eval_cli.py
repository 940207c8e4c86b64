"""The `mindjax eval` command: oracle navigation (the answerer behind the expert) of a run with no
navigator, per question type beside chance; the refusal of an agent driver without one; two
evaluations written side by side, never over each other.

Its run is the fixture run's pretraining (copied, its navigation stages removed) with one bc update
of the smoke budget's config, and it evaluates with the smoke budget's evaluation sizes: the
programs it compiles are those of the experiments' smoke runs, on the same worker
(tests/test_experiments.py), so each is compiled once."""

import json
import os
import shutil

import numpy as np
import pytest

from mindjax.cli import main
from mindjax.data import load_dataset
from mindjax.data.questions import QUESTION_TYPES
from mindjax.eval.evaluate import chance_accuracy
from mindjax.experiments.common import budget
from mindjax.train.config import load_config
from mindjax.train.registry import NAV_STAGES
from mindjax.train.loop import run_stage

pytestmark = pytest.mark.xdist_group("smoke-runs")


def _pretrained_only(mind_run, run):
    """A copy of the fixture run without its navigation stages."""
    shutil.copytree(mind_run, run)
    with open(os.path.join(run, "summary.json")) as f:
        summary = json.load(f)
    for s in NAV_STAGES:
        summary.pop(s)
        shutil.rmtree(os.path.join(run, "checkpoints", s))
    with open(os.path.join(run, "summary.json"), "w") as f:
        json.dump(summary, f)


def test_eval_cli_writes_json_and_markdown(tiny, mind_run, tmp_path, capsys):
    run = str(tmp_path / "run")
    _pretrained_only(mind_run, run)
    b = budget("smoke")
    common = ["--limit", str(b.eval_limit), "--max-actions", str(b.eval_max_actions), "--batch-size",
              str(b.eval_batch), "--quiet"]
    # oracle navigation needs no navigation stage: the answerer behind the expert, per question type
    capsys.readouterr()
    assert main(["eval", "--run", run, "--driver", "expert"] + common) == 0
    printed = json.loads(capsys.readouterr().out)  # stdout is one JSON object, nothing else
    assert {"json", "all", "by_type"} <= set(printed)
    with open(printed["json"]) as f:
        oracle = json.load(f)
    assert os.path.basename(printed["json"]) == "test-no-navigator-expert.json"
    assert oracle["nav_stage"] is None and oracle["untrained"] == ["question", "navigator"]
    assert set(oracle["by_type"]) == set(oracle["aggregate"]) == {"T-10", "T-30", "T-50", "all"}
    chance = chance_accuracy(load_dataset(tiny))
    for level, per_type in oracle["by_type"].items():
        assert set(per_type) == set(QUESTION_TYPES)
        assert sum(v["n"] for v in per_type.values()) == oracle["aggregate"][level]["n"]
        for t, v in per_type.items():
            assert v["chance"] == chance[t]
            mine = [e["accuracy"] for e in oracle["episodes"] if e["valid"] and e["type"] == t
                    and (level == "all" or e["level"] == level)]
            assert v["n"] == len(mine) and (v["accuracy"] == (np.mean(mine) if mine else None))
    assert "per question type" in open(printed["json"][:-5] + ".md").read()
    # an agent driver still needs a navigator
    assert main(["eval", "--run", run] + common) == 2
    assert "train bc first" in capsys.readouterr().err
    cfg = load_config("mind", size=b.size, overrides=b.overrides)
    run_stage("bc", tiny, run, cfg, steps=1, quiet=True)
    args = ["eval", "--run", run] + common
    assert main(args) == 0
    assert main(args) == 0  # a second evaluation is written beside the first, never over it
    files = sorted(os.listdir(os.path.join(run, "eval")))
    assert files == ["test-bc-agent-2.json", "test-bc-agent-2.md", "test-bc-agent.json", "test-bc-agent.md",
                     "test-no-navigator-expert.json", "test-no-navigator-expert.md"]
    with open(os.path.join(run, "eval", "test-bc-agent.json")) as f:
        res = json.load(f)
    assert res["variant"] == "mind" and res["nav_stage"] == "bc" and res["max_actions"] == b.eval_max_actions
    assert "| T-10 |" in open(os.path.join(run, "eval", "test-bc-agent.md")).read()
    assert main(["eval", "--run", str(tmp_path / "nope")]) == 2
