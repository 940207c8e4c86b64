"""Each experiment's smallest budget (`--budget smoke`) end to end: runs, results.json, a report
with one line per claim, and the pictures; a second start continues the finished experiment.

The experiments share the suite's fixture run as their pretraining (`pretrain=`, the CLI's
--pretrain: its perception, vae, imagery and qa are read, never written) and run one after the
other on one worker, so that ablation and fewshot reuse the navigator programs table1 compiled."""

import json
import math
import os

import pytest

from mindjax.eval.intervals import VERDICTS, verdict
from mindjax.experiments import ablation, fewshot, mind_vs_pacman, table1
from mindjax.experiments.common import budget

pytestmark = pytest.mark.xdist_group("smoke-runs")  # with tests/test_eval_cli.py

def _results_pages_round_trip(out, root, name):
    """`experiments/report.py --add OUT` then `--check` on a copy of the README: current, until a
    figure of the written page is changed by hand, or the committed result file is."""
    import shutil

    from mindjax.experiments import report

    root.mkdir()
    shutil.copy(os.path.join(report.root_of_checkout(), "README.md"), root / "README.md")
    (root / "docs").mkdir()
    assert report.main(["--root", str(root), "--add", out]) == 0
    assert report.main(["--root", str(root), "--check"]) == 0
    page = (root / "docs" / "results.md").read_text()
    res = json.loads((root / "docs" / "results" / f"{name}.json").read_text())
    claim = res["claims"][0]
    assert claim["claim"] in page and f"**{claim['verdict']}**" in page
    # the committed per-episode values give the committed intervals back
    from mindjax.eval.intervals import bootstrap_mean
    from mindjax.experiments.common import episodes_of, records_from_file

    episodes = report.load_episodes(str(root), name)
    for field, rows in res["intervals"].items():
        recs = records_from_file(episodes, field)
        for row, per in rows.items():
            for lv, cells in per.items():
                assert bootstrap_mean(episodes_of(recs[row]), "success", lv) == cells["success"], (field, row, lv)
    digits = [i for i, ch in enumerate(page) if ch.isdigit() and page[i - 1] == "."]
    assert digits, "the page shows no figure"
    i = digits[len(digits) // 2]
    (root / "docs" / "results.md").write_text(page[:i] + str((int(page[i]) + 1) % 10) + page[i + 1:])
    assert report.main(["--root", str(root), "--check"]) == 1
    assert report.main(["--root", str(root)]) == 0 and report.main(["--root", str(root), "--check"]) == 0
    res["claims"][0]["difference"] = (claim["difference"] or 0.0) + 0.5  # a result file changed: the page is stale
    (root / "docs" / "results" / f"{name}.json").write_text(json.dumps(res))
    assert report.main(["--root", str(root), "--check"]) == 1


def _trained_state(out):
    """{file: bytes} of every run folder's summary.json and metrics.jsonl: what training writes."""
    got = {}
    for root, _, files in os.walk(out):
        for f in files:
            if f in ("summary.json", "metrics.jsonl"):
                with open(os.path.join(root, f), "rb") as fh:
                    got[os.path.relpath(os.path.join(root, f), out)] = fh.read()
    return got


def _files(root):
    """Every file under root, with its size and modification time."""
    return {os.path.relpath(os.path.join(d, f), root): (os.path.getsize(os.path.join(d, f)),
                                                        os.path.getmtime(os.path.join(d, f)))
            for d, _, files in os.walk(root) for f in files}


def _a2c_records(out, pattern):
    """The a2c stage's metrics (every update: the smoke budget logs each) of the runs named
    pattern.format(seed) over the budget's seeds."""
    from mindjax.train.runs import RunDir

    recs = []
    for seed in budget("smoke").seeds:
        got = RunDir(os.path.join(out, pattern.format(seed)), {}, True).read_metrics("a2c")
        assert len(got) == budget("smoke").steps["a2c"], (pattern, seed)
        recs += got
    for r in recs:
        assert all(math.isfinite(r[k]) for k in ("loss", "return", "r_p", "r_m", "r_f")), r
        assert r["return"] == pytest.approx(r["r_p"] + r["r_m"] + r["r_f"], abs=1e-5)
    return recs


def _table1_runs(out):
    # pacman has no imagination: no planned reward, while its progress reward pays
    pac = _a2c_records(out, "pacman-s{}")
    assert all(r["r_m"] == 0.0 for r in pac) and any(r["r_p"] != 0.0 for r in pac)
    assert any(r["r_m"] != 0.0 for r in _a2c_records(out, "mind-s{}"))  # mind's is on


def _ablation_runs(out):
    # each switch turns its reward off and nothing else
    no_rp = _a2c_records(out, "mind-a2c-no_progressive-s{}")
    assert all(r["r_p"] == 0.0 for r in no_rp) and any(r["r_m"] != 0.0 for r in no_rp)
    assert any(r["d_delta"] != 0.0 for r in no_rp)  # the agent moved: r_p would not have been 0
    no_rm = _a2c_records(out, "mind-a2c-no_planned-s{}")
    assert all(r["r_m"] == 0.0 for r in no_rm) and any(r["r_p"] != 0.0 for r in no_rm)
    neither = _a2c_records(out, "mind-a2c-no_progressive-no_planned-s{}")
    assert all(r["r_p"] == 0.0 and r["r_m"] == 0.0 for r in neither)
    full = _a2c_records(out, "mind-a2c-full-s{}")
    assert any(r["r_p"] != 0.0 for r in full) and any(r["r_m"] != 0.0 for r in full)


def _mind_vs_pacman_runs(out):
    """The control's PACMAN has MIND's planner and imagery state in its planner; the zeroed rows are
    the same navigators as MIND's, evaluated with the planner reading zeros, and they act otherwise."""
    mind, pacman, equal = (_config(out, f"{p}-s0")["agent"] for p in ("mind", "pacman", "pacman-equal"))
    assert equal["navigator"]["hidden"] == mind["navigator"]["hidden"] + mind["imagery"]["hidden"]
    assert pacman["navigator"]["hidden"] == mind["navigator"]["hidden"]
    others = lambda nav: {k: v for k, v in nav.items() if k != "hidden"}  # noqa: E731
    assert others(equal["navigator"]) == others(pacman["navigator"])
    res = json.load(open(os.path.join(out, "results.json")))
    eps = res["episodes"]["rows"]
    for stage in ("BC", "BC+A2C"):
        on, off = eps[f"MIND ({stage})"][0], eps[f"MIND ({stage}){mind_vs_pacman.ZEROED}"][0]
        assert any(on[m] != off[m] for m in ("episode_length", "d_T", "d_min")), stage


def _config(out, run):
    with open(os.path.join(out, run, "config.json")) as f:
        return json.load(f)


CHECK_RUNS = {table1: _table1_runs, ablation: _ablation_runs, fewshot: lambda out: None,
              mind_vs_pacman: _mind_vs_pacman_runs}


# the default run keeps ablation's smoke (every part of an experiment: runs, claims, intervals,
# report, results pages, the restart); the other three cost 450, 185 and 55 s on CI: --slow
@pytest.mark.parametrize("module, n_rows, pictures", [
    pytest.param(table1, 13, (), marks=pytest.mark.slow),
    (ablation, 5, ("ablation.png",)),
    pytest.param(fewshot, 0, ("fewshot_accuracy.png", "fewshot_d_delta.png", "learning_curves.png"),
                 marks=pytest.mark.slow),
    pytest.param(mind_vs_pacman, 10, (), marks=pytest.mark.slow),
])
def test_experiment_smoke(module, n_rows, pictures, tiny, mind_run, tmp_path):
    out = str(tmp_path / module.__name__.rsplit(".", 1)[1])
    shared = _files(mind_run)
    res = module.run(out, "smoke", data=tiny, quiet=True, pretrain=mind_run)
    with open(os.path.join(out, "results.json")) as f:
        saved = json.load(f)
    assert saved["budget"] == "smoke" and saved["claims"]
    report = open(os.path.join(out, "report.md")).read()
    verdicts = [line for line in report.splitlines() if line.startswith("- **")]
    assert len(verdicts) == len(res["claims"])
    assert [line[4:line.index("**", 4)] for line in verdicts] == [c["verdict"] for c in res["claims"]]
    assert all(c["verdict"] in VERDICTS for c in res["claims"])
    for c in res["claims"]:  # each verdict follows from its own interval, in the claim's direction
        assert c["verdict"] == verdict(c["interval"], c["higher_is_better"]), c
        if c["difference"] is not None:
            assert c["difference"] == pytest.approx(c["a"]["mean"] - c["b"]["mean"])
            assert c["interval"][0] <= c["interval"][1]
    fields = ("rows", "rows_random_heading") if module in (table1, mind_vs_pacman) else ("rows",)
    if n_rows:
        for field in fields:
            assert len(saved[field]) == n_rows
            # two navigator seeds; the rows with nothing trained per seed (oracle, forward-only) once
            once = table1.ONE_EVALUATION if module is table1 else ("oracle navigation",)
            assert all(len(aggs) == (1 if name in once else 2) for name, aggs in saved[field].items())
            assert all(len(saved["episodes"][field][name]) == len(aggs) for name, aggs in saved[field].items())
            for name, per in saved["intervals"][field].items():  # every row of every table: mean and interval
                for lv, cells in per.items():
                    for m, cell in cells.items():
                        assert cell["mean"] is None or cell["interval"][0] <= cell["mean"] <= cell["interval"][1], \
                            (field, name, lv, m)
        if module is table1:  # the scripted rows by their definitions
            oracle = saved["rows"][table1.ORACLE][0]["T-10"]
            # from T-10 the expert's path reaches the target's position within the smoke's 10 actions
            assert oracle["n"] > 0 and oracle["d_T"] < 0.125, oracle
            for field in fields:
                for lv, agg in saved[field]["forward-only"][0].items():
                    if agg["n"]:  # walks ahead to the end of its actions and never stops
                        assert agg["stop"] == 0 and agg["episode_length"] == budget("smoke").eval_max_actions, \
                            (field, lv, agg)
        n_eps = len(saved["episodes"]["index"]["question"])
        assert n_eps == 3 * budget("smoke").eval_limit  # every evaluated question at every level
    else:
        assert saved["sizes"] == [8, 16]
    for p in pictures:
        assert os.path.getsize(os.path.join(out, p)) > 1000
    CHECK_RUNS[module](out)
    _results_pages_round_trip(out, tmp_path / "checkout", module.__name__.rsplit(".", 1)[1])
    # started again, the finished experiment is read back, not retrained or overwritten
    trained = _trained_state(out)
    assert len(trained) >= 2
    again = module.run(out, "smoke", data=tiny, quiet=True, pretrain=mind_run)
    assert [c["verdict"] for c in again["claims"]] == [c["verdict"] for c in res["claims"]]
    assert _trained_state(out) == trained  # no stage ran again: no summary or metrics line was written
    with pytest.raises(ValueError, match="budget"):
        module.run(out, "cpu", data=tiny, quiet=True, pretrain=mind_run)
    with pytest.raises(ValueError, match="pretraining"):  # started again with its own pretraining
        module.run(out, "smoke", data=tiny, quiet=True)
    assert _trained_state(out) == trained
    assert _files(mind_run) == shared  # the shared pretraining run was only read: no file added or changed


def test_a_pretrain_run_without_every_pretraining_stage_is_refused_naming_it(tiny, tmp_path):
    from mindjax.experiments.common import Experiment, budget

    run = tmp_path / "half"
    run.mkdir()
    (run / "summary.json").write_text(json.dumps({s: {"steps": 2} for s in ("perception", "vae", "qa")}))
    out = tmp_path / "exp"
    with pytest.raises(ValueError, match=r"--pretrain .*\['imagery'\] have not finished"):
        Experiment(str(out), budget("smoke"), tiny, quiet=True, pretrain=str(run))
    with pytest.raises(ValueError, match="no summary.json"):
        Experiment(str(out), budget("smoke"), tiny, quiet=True, pretrain=str(tmp_path))
    assert not out.exists()  # refused before anything was written
    # stages finished in the run it took models from (--from) count, as the stages reading it find them
    world = tmp_path / "world-model"
    world.mkdir()
    (world / "summary.json").write_text(json.dumps({s: {"steps": 2, "init_from": str(run)} for s in ("vae", "imagery")}))
    Experiment(str(out), budget("smoke"), tiny, quiet=True, pretrain=str(world))
    (world / "summary.json").write_text(json.dumps({"vae": {"steps": 2, "init_from": str(run)}}))
    with pytest.raises(ValueError, match=r"\['imagery'\] have not finished"):  # ... but not a stage of neither
        Experiment(str(tmp_path / "exp2"), budget("smoke"), tiny, quiet=True, pretrain=str(world))
