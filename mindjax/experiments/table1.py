"""The paper's Table 1 on mindjax houses: navigation (success, SPL, d_T, d_delta, d_min, stop) and QA
accuracy at T-10/30/50 on the test split, each a mean with its 95% interval over questions and
seeds, under the paper's spawn headings and under random ones (the heading control), for

    Blindfold              question-only answerer (bag of words), blind navigator (BC)
    PACMAN (BC)            PACMAN (BC+DAgger)   PACMAN (BC+REINFORCE)    PACMAN (BC+A2C)
    MIND (BC)              MIND (BC+DAgger)     MIND (BC+A2C)
    forward-only, random   scripted navigators with MIND's answerer (Wijmans et al. 2019)
    map navigator          builds a map from depth and the perception model's segmentation, explores
                           its frontiers, walks to a viewpoint of the object it detects
                           (`mindjax.sim.mapping`); "(true segmentation)" reads the camera's labels
    oracle navigation      the expert walks, MIND's pretrained answerer answers: the ceiling

One shared pretraining run (perception, VAE, imagery model, QA, seed 0) feeds every navigator;
navigators are trained per seed. DAgger (imitation on the navigator's own rollouts, relabelled by
the corrective walker: `mindjax.train.dagger`) is not in the paper; its rows show what imitation
reaches once it sees the states its own errors lead to. The RL rows start from bc, as the paper's."""

from __future__ import annotations


from mindjax.experiments import common
from mindjax.experiments.common import (
    Experiment, budget, claims_markdown, compare, episode_file, summarise, table_markdown, write_report,
)

LEVELS_CLAIMED = ("T-10", "T-30")
MAP_ROWS = {"map navigator": "map", "map navigator (true segmentation)": "map-truth"}  # row -> eval driver
ROWS = ("Blindfold", "PACMAN (BC)", "PACMAN (BC+DAgger)", "PACMAN (BC+REINFORCE)", "PACMAN (BC+A2C)", "MIND (BC)",
        "MIND (BC+DAgger)", "MIND (BC+A2C)", "forward-only", "random", *MAP_ROWS, "oracle navigation (expert + QA)")
ORACLE = ROWS[-1]
ONE_EVALUATION = (ORACLE, "forward-only", *MAP_ROWS)  # the rows with nothing trained per seed
LEARNED = ROWS[1:8]
WALKERS = ("forward-only", "random")
# what each table shows, in its order: (metric, title)
TABLES = (("success", "success (stopped within the success radius; higher is better)"),
          ("spl", "SPL (success weighted by path length; higher is better)"),
          ("d_T", "d_T (m, lower is better)"),
          ("d_delta", "d_delta (m, higher is better)"),
          ("d_min", "d_min (m, lower is better)"),
          ("oracle_success", "oracle success (came within the radius; higher is better)"),
          ("stop", "stop rate (episodes the navigator ended itself)"),
          ("episode_length", "actions per episode"),
          ("accuracy", "QA accuracy"))
PROTOCOLS = {"rows": "expert", "rows_random_heading": "random"}


def protocol_tables(intervals: dict, order) -> list:
    """Markdown: per spawn-heading protocol, one table per metric of TABLES, rows in `order`
    (`intervals`: a results file's {field: summarise(...)})."""
    lines = []
    for field, heading in PROTOCOLS.items():
        lines += [f"### Spawn heading: {heading}", ""]
        for metric, title in TABLES:
            lines += [f"#### {title}", "", *table_markdown(intervals[field], (metric,), order=order), ""]
    return lines


def _evaluate_rows(exp: Experiment, spawn_heading: str) -> dict:
    """{row: [record per seed]} of every Table 1 row under one spawn-heading protocol."""
    rows = {k: [] for k in ROWS}
    # the ceiling: the shared pretraining's answerer behind the dataset's expert (no navigator trained);
    # forward-only has no randomness and the same answerer, so it too is one evaluation, not one per
    # seed; so is the map navigator, which trains nothing and reads the shared perception model
    for row, driver in ((ORACLE, "expert"), ("forward-only", "forward"), *MAP_ROWS.items()):
        rows[row].append(exp.evaluate("pretrain", driver=driver, spawn_heading=spawn_heading))
    for seed in exp.budget.seeds:
        ev = lambda run, stage, driver="agent": exp.evaluate(run, stage, driver, seed, spawn_heading)  # noqa: E731
        rows["Blindfold"].append(ev(f"blindfold-s{seed}", "bc"))
        for stage, label in (("bc", "BC"), ("dagger", "BC+DAgger"), ("reinforce", "BC+REINFORCE"), ("a2c", "BC+A2C")):
            rows[f"PACMAN ({label})"].append(ev(f"pacman-s{seed}", stage))
        for stage, label in (("bc", "BC"), ("dagger", "BC+DAgger"), ("a2c", "BC+A2C")):
            rows[f"MIND ({label})"].append(ev(f"mind-s{seed}", stage))
        rows["random"].append(ev(f"mind-s{seed}", "bc", "random"))
    return rows


def _claims(rows: dict, random_rows: dict) -> list:
    claims = []
    for lv in LEVELS_CLAIMED:
        for base in ("PACMAN (BC+REINFORCE)", "PACMAN (BC+A2C)"):
            claims.append(compare(f"MIND (BC+A2C) has a better d_delta than {base} at {lv}", "MIND (BC+A2C)",
                                  rows["MIND (BC+A2C)"], base, rows[base], "d_delta", lv))
    for lv in ("T-10", "T-30", "T-50"):
        claims.append(compare(f"MIND (BC+A2C) answers better than PACMAN (BC+REINFORCE) at {lv}", "MIND (BC+A2C)",
                              rows["MIND (BC+A2C)"], "PACMAN (BC+REINFORCE)", rows["PACMAN (BC+REINFORCE)"],
                              "accuracy", lv))
    claims.append(compare("MIND (BC) has a better d_delta than PACMAN (BC+REINFORCE) (all levels)", "MIND (BC)",
                          rows["MIND (BC)"], "PACMAN (BC+REINFORCE)", rows["PACMAN (BC+REINFORCE)"], "d_delta"))
    claims.append(compare("RL fine-tuning boosts answering: MIND (BC+A2C) vs MIND (BC) (all levels)", "MIND (BC+A2C)",
                          rows["MIND (BC+A2C)"], "MIND (BC)", rows["MIND (BC)"], "accuracy"))
    for scripted in WALKERS:
        claims.append(compare(f"MIND (BC+A2C) navigates better than the {scripted} baseline (d_T, all levels)",
                              "MIND (BC+A2C)", rows["MIND (BC+A2C)"], scripted, rows[scripted], "d_T",
                              higher_is_better=False))
    # the heading control: what is left of each learned row's lead once the spawn no longer points the way
    for scripted in ("random", "Blindfold"):
        for lv in ("T-10", "T-30", "T-50"):
            claims.append(compare(f"with random spawn headings, MIND (BC+A2C) succeeds more often than {scripted} at {lv}",
                                  "MIND (BC+A2C)", random_rows["MIND (BC+A2C)"], scripted, random_rows[scripted],
                                  "success", lv))
    return claims


def run(out: str, budget_name: str = "cpu", data=None, quiet=False, workers=2, pretrain=None, seeds=None, limit=None) -> dict:
    exp = Experiment(out, budget(budget_name, seeds, limit), data, quiet, workers, pretrain)
    exp.pretrain()
    for seed in exp.budget.seeds:  # train every navigator first: evaluation then runs its programs back to back
        exp.train(f"blindfold-s{seed}", "blindfold", ("qa", "bc"), seed)
        exp.train(f"pacman-s{seed}", "pacman", ("bc", "dagger", "reinforce", "a2c"), seed)
        exp.train(f"mind-s{seed}", "mind", ("bc", "dagger", "a2c"), seed)
    records = {field: _evaluate_rows(exp, heading) for field, heading in PROTOCOLS.items()}
    claims = _claims(records["rows"], records["rows_random_heading"])
    metrics = tuple(m for m, _ in TABLES)
    results = {"experiment": "table1", "budget": exp.budget.name, "wall_s": exp.wall(), **exp.about(),
               **{field: {k: [r["aggregate"] for r in v] for k, v in recs.items()} for field, recs in records.items()},
               "intervals": {field: summarise(recs, metrics) for field, recs in records.items()},
               "claims": claims, "episodes": episode_file(records)}
    exp.write("results.json", results)
    write_report(exp, "Table 1 on mindjax houses", report_lines(results))
    return results


def report_lines(results: dict) -> list:
    """The report's Markdown (what `experiments/report.py` writes into docs/results.md too)."""
    lines = []
    for field, heading in PROTOCOLS.items():
        what = ("the paper's protocol: each spawn faces along the expert's way in" if heading == "expert" else
                "the heading control: the same spawn positions, a uniform random heading")
        lines += [f"### Spawn heading: {heading} ({what})", ""]
        for metric, title in TABLES:
            lines += [f"#### {title}", "", *table_markdown(results["intervals"][field], (metric,), order=ROWS), ""]
    lines += ["### The paper's claims (and the heading control's)", "", *claims_markdown(results["claims"]), "",
              "Each cell is the mean over the navigator seeds' valid episodes with its 95% interval; a claim's "
              "verdict comes from the 95% interval of the paired difference (same questions and levels), "
              "resampling questions and seeds (`mindjax.eval.intervals`): supported only when it excludes 0 in "
              "the claim's direction. One pretraining run (seed 0) is shared by every navigator."]
    return lines


def main(argv=None):
    return common.main("table1", run, __doc__, argv)


if __name__ == "__main__":
    main()
