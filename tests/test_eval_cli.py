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

from mindjax.cli import EXIT_REFUSED, main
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
    assert main(["eval", "--run", run] + common) == EXIT_REFUSED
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
    # the same navigator with its imagination zeroed: its own file, recorded as such
    assert main(args + ["--zero-imagination"]) == 0
    with open(os.path.join(run, "eval", "test-bc-agent-zero-imagination.json")) as f:
        zeroed = json.load(f)
    assert zeroed["zero_imagination"] is True and res.get("zero_imagination") is False
    assert [e["question"] for e in zeroed["episodes"]] == [e["question"] for e in res["episodes"]]
    capsys.readouterr()
    assert main(["eval", "--run", run, "--driver", "expert", "--zero-imagination"] + common) == EXIT_REFUSED  # no planner
    assert "--zero-imagination" in capsys.readouterr().err
    assert main(["eval", "--run", str(tmp_path / "nope")]) == EXIT_REFUSED


def test_eval_cli_spawn_heading_success_radius_and_compare(mind_run, tmp_path, capsys):
    run = str(tmp_path / "run")
    _pretrained_only(mind_run, run)
    b = budget("smoke")
    common = ["eval", "--run", run, "--driver", "expert", "--max-actions", "60", "--batch-size", str(b.eval_batch),
              "--quiet"]
    capsys.readouterr()
    # bad input: named, exit 3 (refused), nothing written
    assert main(common + ["--success-radius", "0"]) == EXIT_REFUSED
    assert "--success-radius" in capsys.readouterr().err
    assert not os.path.exists(os.path.join(run, "eval"))
    with pytest.raises(SystemExit) as e:
        main(common + ["--spawn-heading", "sideways"])
    assert e.value.code == 2 and "--spawn-heading" in capsys.readouterr().err
    paths = {}
    for heading in ("expert", "random"):
        assert main(common + ["--limit", "4", "--spawn-heading", heading]) == 0
        paths[heading] = json.loads(capsys.readouterr().out)["json"]
    ev = {h: json.load(open(p)) for h, p in paths.items()}
    assert ev["random"]["spawn_heading"] == "random" and ev["expert"]["success_radius"] == 0.5
    for e_exp, e_rnd in zip(ev["expert"]["episodes"], ev["random"]["episodes"]):
        assert (e_exp["question"], e_exp["level"]) == (e_rnd["question"], e_rnd["level"])
        assert e_rnd["d_0"] == pytest.approx(e_exp["d_0"], abs=1e-5)  # the same positions
        if e_exp["valid"]:  # the expert turns back to its heading on the spot, then walks the same path
            assert e_exp["success"] == 1.0 and e_exp["spl"] > 0.9
            assert e_rnd["d_T"] == pytest.approx(e_exp["d_T"], abs=0.05)
            assert e_exp["episode_length"] <= e_rnd["episode_length"] <= e_exp["episode_length"] + 20
    assert any(e["episode_length"] > f["episode_length"]
               for e, f in zip(ev["random"]["episodes"], ev["expert"]["episodes"]) if e["valid"])
    # the paired comparison of the two: the expert's path is the same, so d_T ties
    assert main(["compare", "--a", paths["random"], "--b", paths["expert"], "--metric", "episode_length",
                 "--lower-is-better"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["difference"] > 0 and got["verdict"] in ("contradicted", "tie")
    # files of other questions are refused, naming both
    assert main(common + ["--limit", "2"]) == 0
    other = json.loads(capsys.readouterr().out)["json"]
    assert main(["compare", "--a", paths["expert"], "--b", other, "--metric", "d_T"]) == EXIT_REFUSED
    err = capsys.readouterr().err
    assert "different episodes" in err and os.path.basename(other) in err
