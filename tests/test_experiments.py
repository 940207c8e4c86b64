"""Each experiment's smallest budget (`--budget smoke`) end to end: runs, results.json, a report
with one line per claim, and the pictures; a second start continues the finished experiment."""

import json
import os

import pytest

from mindjax.experiments import ablation, fewshot, table1

# every verdict `mindjax.experiments.common.compare` can give
VERDICTS = {"supported", "weakly supported (within one std)", "not supported", "not supported (within one std)",
            "untested (no valid episodes)"}


def _trained_state(out):
    """{file: bytes} of every run folder's summary.json and metrics.jsonl: what training writes."""
    got = {}
    for root, _, files in os.walk(out):
        for f in files:
            if f in ("summary.json", "metrics.jsonl"):
                with open(os.path.join(root, f), "rb") as fh:
                    got[os.path.relpath(os.path.join(root, f), out)] = fh.read()
    return got


@pytest.mark.parametrize("module, n_rows, pictures", [
    (table1, 9, ()),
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
    assert [line[4:line.index("**", 4)] for line in verdicts] == [c["verdict"] for c in res["claims"]]
    assert all(c["verdict"] in VERDICTS for c in res["claims"])
    if n_rows:
        assert len(saved["rows"]) == n_rows
        # two navigator seeds; the oracle row (one shared pretraining) once
        assert all(len(aggs) == (1 if name.startswith("oracle") else 2) for name, aggs in saved["rows"].items())
    else:
        assert saved["sizes"] == [8, 16]
    for p in pictures:
        assert os.path.getsize(os.path.join(out, p)) > 1000
    # started again, the finished experiment is read back, not retrained or overwritten
    trained = _trained_state(out)
    assert len(trained) >= 2
    again = module.run(out, "smoke", data=tiny, quiet=True)
    assert [c["verdict"] for c in again["claims"]] == [c["verdict"] for c in res["claims"]]
    assert _trained_state(out) == trained  # no stage ran again: no summary or metrics line was written
    with pytest.raises(ValueError, match="budget"):
        module.run(out, "cpu", data=tiny, quiet=True)
    assert _trained_state(out) == trained
