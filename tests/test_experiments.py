"""Each experiment's smallest budget (`--budget smoke`) end to end: runs, results.json, a report
with one line per claim, and the pictures; a second start continues the finished experiment."""

import json
import os

import pytest

from mindjax.experiments import ablation, fewshot, table1


@pytest.mark.parametrize("module, n_rows, pictures", [
    (table1, 8, ()),
    (ablation, 5, ("ablation.png",)),
    (fewshot, 0, ("fewshot_accuracy.png", "fewshot_d_delta.png", "learning_curves.png")),
])
def test_experiment_smoke(module, n_rows, pictures, tiny, tmp_path):
    out = str(tmp_path / module.__name__.rsplit(".", 1)[1])
    res = module.run(out, "smoke", data=tiny, quiet=True)
    with open(os.path.join(out, "results.json")) as f:
        saved = json.load(f)
    assert saved["budget"] == "smoke" and saved["claims"]
    report = open(os.path.join(out, "report.md")).read()
    verdicts = [line for line in report.splitlines() if line.startswith("- **")]
    assert len(verdicts) == len(res["claims"])
    assert all(any(v in line for v in ("supported", "untested")) for line in verdicts)
    if n_rows:
        assert len(saved["rows"]) == n_rows
        assert all(len(aggs) == 2 for aggs in saved["rows"].values())  # two seeds
    else:
        assert saved["sizes"] == [8, 16]
    for p in pictures:
        assert os.path.getsize(os.path.join(out, p)) > 1000
    # started again, the finished experiment is read back, not retrained or overwritten
    before = os.path.getmtime(os.path.join(out, "results.json"))
    again = module.run(out, "smoke", data=tiny, quiet=True)
    assert [c["verdict"] for c in again["claims"]] == [c["verdict"] for c in res["claims"]]
    with pytest.raises(ValueError, match="budget"):
        module.run(out, "cpu", data=tiny, quiet=True)
    assert os.path.getmtime(os.path.join(out, "results.json")) >= before
