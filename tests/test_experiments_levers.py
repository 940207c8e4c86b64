"""The levers experiment at the smoke budget, one seed: each lever's runs train under the config
that names it (and only it), every row and claim comes back with verdicts that follow from their
intervals, and a second start reads the finished experiment back. It pretrains its own three
PACMAN runs (RGB, depth, off-target answerer), so it cannot share the fixture run: about 3 minutes
on 2 cores with the suite's compile cache warm."""

import json
import os

import pytest

from mindjax.eval.intervals import VERDICTS, verdict
from mindjax.experiments import levers
from test_experiments import _trained_state as _trained

pytestmark = pytest.mark.xdist_group("smoke-runs")


def _config(out, run):
    with open(os.path.join(out, run, "config.json")) as f:
        return json.load(f)


@pytest.mark.slow  # 135 s on CI: the levers experiment end to end
def test_levers_smoke(tiny, tmp_path):
    out = str(tmp_path / "levers")
    res = levers.run(out, "smoke", data=tiny, quiet=True, seeds=[0])
    saved = json.loads(open(os.path.join(out, "results.json")).read())
    for field in ("rows", "rows_random_heading"):
        assert set(saved[field]) == set(levers.ROWS)
        assert all(len(aggs) == 1 for aggs in saved[field].values())  # one seed
    assert saved["seeds"] == [0]
    # each lever is its config's one difference from the baseline
    agent = {run: _config(out, run)["agent"] for run in ("pacman-s0", "pacman-aux-s0", "pacman-depth-s0")}
    assert agent["pacman-s0"]["navigator"]["aux_heads"] == []
    assert agent["pacman-aux-s0"]["navigator"]["aux_heads"] == ["progress", "stop_near"]
    assert agent["pacman-depth-s0"]["perception"]["depth_input"] is True
    assert agent["pacman-s0"]["perception"]["depth_input"] is False
    qa_stage = os.path.join(out, "pretrain-offtarget", "checkpoints", "qa")
    assert os.path.isdir(qa_stage)
    summary = json.loads(open(os.path.join(out, "pretrain-offtarget", "summary.json")).read())
    assert "qa" in summary and "perception" not in summary  # its perception is pretrain's
    claims = res["claims"]
    assert len(claims) == (len(levers.LEARNED) * 3 * 3 * 2 + (len(levers.LEARNED) - 1) * 3
                           + (len(levers.LEARNED) + 5) * 3)
    for c in claims:
        assert c["verdict"] in VERDICTS and c["verdict"] == verdict(c["interval"], c["higher_is_better"]), c
    report = open(os.path.join(out, "report.md")).read()
    assert sum(line.startswith("- **") for line in report.splitlines()) == len(claims)
    trained = _trained(out)
    again = levers.run(out, "smoke", data=tiny, quiet=True, seeds=[0])
    assert [c["verdict"] for c in again["claims"]] == [c["verdict"] for c in claims]
    assert _trained(out) == trained  # nothing trained again
    with pytest.raises(ValueError, match="--pretrain"):
        levers.run(str(tmp_path / "other"), "smoke", data=tiny, quiet=True, pretrain=out)
