"""What moves navigation on unseen houses: each lever alone against the same PACMAN (BC) navigator,
and the answerers behind them against the blindfold, on the test split under both spawn-heading
protocols, each cell a mean with its 95% interval over questions and seeds.

    PACMAN (BC)                          the baseline: RGB perception, bc as the budget trains it
    PACMAN (BC) + aux heads              bc also trains read-outs of the navigator's state: the actions
                                         left to the target and whether the stop is near
                                         (`agent.navigator.aux_heads`)
    PACMAN (BC), depth input             perception (pretrained again) and so the navigator read depth
                                         as a fourth channel (`agent.perception.depth_input`)
    PACMAN (BC), off-target answerer     the same navigator's pretraining, its answerer trained also on
                                         frames off the target (`qa.recovery_share`)
    forward-only, random                 the scripted walkers, with the baseline's answerer
    oracle navigation                    the expert walks, the baseline's answerer answers: the ceiling
    oracle, off-target answerer          the expert walks, the off-target answerer answers
    random, off-target answerer          the random walker, the off-target answerer
    Blindfold                            the blind navigator (bc on no frames) and the question-only
                                         answerer

Every row reads one of three pretraining runs, each perception and qa at the stages' own budgets
(PACMAN has no world model to pretrain): `pretrain` (RGB), `pretrain-depth` (depth input) and
`pretrain-offtarget` (pretrain's perception, qa trained again with recovery frames). The
dataset's size is the other lever: run the experiment with `--data` a dataset of another preset
(`mindjax data generate --preset medium`) and compare the two results files. The claims are
those the navigation targets ask for: every learned row against the random walker, forward-only
and the blind navigator, on success and d_T at every level under random headings; each lever
against the baseline; each answerer against the blindfold answerer at every level."""

from __future__ import annotations

from mindjax.experiments import common
from mindjax.experiments.common import (
    Experiment, budget, claims_markdown, compare, episode_file, summarise, write_report,
)
from mindjax.experiments.table1 import PROTOCOLS, TABLES, protocol_tables

DEPTH = {"agent.perception.depth_input": True}
AUX = {"agent.navigator.aux_heads": ["progress", "stop_near"]}
OFF_TARGET = {"qa.recovery_share": 0.5}
PRETRAINING = ("perception", "qa")
BASE = "PACMAN (BC)"
# navigator rows: (run name prefix, variant, stages, pretraining run, config overrides)
NAVIGATORS = {BASE: ("pacman", "pacman", ("bc",), "pretrain", {}),
              "PACMAN (BC) + aux heads": ("pacman-aux", "pacman", ("bc",), "pretrain", AUX),
              "PACMAN (BC), depth input": ("pacman-depth", "pacman", ("bc",), "pretrain-depth", DEPTH),
              "PACMAN (BC), off-target answerer": ("pacman-offtarget", "pacman", ("bc",), "pretrain-offtarget", {}),
              "Blindfold": ("blindfold", "blindfold", ("qa", "bc"), "pretrain", {})}
LEARNED = tuple(NAVIGATORS)[:-1]
# rows with no navigator trained: (run, driver, one evaluation for all seeds)
WALKERS = {"forward-only": ("pretrain", "forward", True), "random": ("pretrain", "random", False),
           "oracle navigation": ("pretrain", "expert", True),
           "oracle, off-target answerer": ("pretrain-offtarget", "expert", True),
           "random, off-target answerer": ("pretrain-offtarget", "random", False)}
ROWS = (*NAVIGATORS, *WALKERS)
LEVELS = ("T-10", "T-30", "T-50")


def _pretrain(exp: Experiment) -> None:
    exp.train("pretrain", "pacman", PRETRAINING, seed=0, init_from=None)
    exp.train("pretrain-depth", "pacman", PRETRAINING, seed=0, extra=DEPTH, init_from=None)
    exp.train("pretrain-offtarget", "pacman", ("qa",), seed=0, extra=OFF_TARGET, init_from="pretrain")


def _evaluate_rows(exp: Experiment, spawn_heading: str) -> dict:
    rows = {k: [] for k in ROWS}
    for name, (run, driver, once) in WALKERS.items():
        for seed in exp.budget.seeds[:1] if once else exp.budget.seeds:
            rows[name].append(exp.evaluate(run, driver=driver, seed=seed, spawn_heading=spawn_heading))
    for name, (prefix, *_) in NAVIGATORS.items():
        for seed in exp.budget.seeds:
            rows[name].append(exp.evaluate(f"{prefix}-s{seed}", "bc", seed=seed, spawn_heading=spawn_heading))
    return rows


def _claims(rows: dict, random_rows: dict) -> list:
    claims = []
    for name in LEARNED:
        for other in ("random", "forward-only", "Blindfold"):
            for lv in LEVELS:
                claims.append(compare(f"random headings: {name} succeeds more often than {other} at {lv}", name,
                                      random_rows[name], other, random_rows[other], "success", lv))
                claims.append(compare(f"random headings: {name} ends closer than {other} at {lv} (d_T)", name,
                                      random_rows[name], other, random_rows[other], "d_T", lv,
                                      higher_is_better=False))
    for name in LEARNED[1:]:
        for lv in LEVELS:
            claims.append(compare(f"{name} succeeds more often than {BASE} at {lv}", name, rows[name], BASE,
                                  rows[BASE], "success", lv))
    answerers = [*LEARNED, "random", "forward-only", "random, off-target answerer", "oracle navigation",
                 "oracle, off-target answerer"]
    for name in answerers:
        for lv in LEVELS:
            claims.append(compare(f"QA behind {name} beats the blindfold answerer at {lv}", name, rows[name],
                                  "Blindfold", rows["Blindfold"], "accuracy", lv))
    return claims


def run(out: str, budget_name: str = "cpu", data=None, quiet=False, workers=2, pretrain=None, seeds=None, limit=None) -> dict:
    if pretrain:
        raise ValueError("--pretrain: the levers experiment pretrains its own three PACMAN runs (RGB, depth, "
                         "off-target answerer); it cannot share another experiment's")
    exp = Experiment(out, budget(budget_name, seeds, limit), data, quiet, workers)
    _pretrain(exp)
    for seed in exp.budget.seeds:
        for prefix, variant, stages, source, extra in NAVIGATORS.values():
            exp.train(f"{prefix}-s{seed}", variant, stages, seed, extra=extra, init_from=source)
    records = {field: _evaluate_rows(exp, heading) for field, heading in PROTOCOLS.items()}
    claims = _claims(records["rows"], records["rows_random_heading"])
    metrics = tuple(m for m, _ in TABLES)
    results = {"experiment": "levers", "budget": exp.budget.name, "wall_s": exp.wall(), **exp.about(),
               **{field: {k: [r["aggregate"] for r in v] for k, v in recs.items()} for field, recs in records.items()},
               "intervals": {field: summarise(recs, metrics) for field, recs in records.items()},
               "claims": claims, "episodes": episode_file(records)}
    exp.write("results.json", results)
    write_report(exp, "Navigation levers on mindjax houses", report_lines(results))
    return results


def report_lines(results: dict) -> list:
    return [*protocol_tables(results["intervals"], ROWS), "### Claims", "", *claims_markdown(results["claims"])]


def main(argv=None):
    return common.main("levers", run, __doc__, argv)


if __name__ == "__main__":
    main()
