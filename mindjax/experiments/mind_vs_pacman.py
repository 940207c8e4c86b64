"""MIND against PACMAN, with the two controls that say what a difference between them means, over
enough navigator seeds (5 by default) that the verdict is not the noise's, on the test split under
both spawn-heading protocols.

    MIND (BC), MIND (BC+A2C)              the paper's MIND: the planner reads the imagery model's h_t
    ..., imagination zeroed               the same trained navigators, the planner reading zeros
                                          where it reads h_t (`Agent.zero_imagination`): does a
                                          trained MIND use what it imagines?
    PACMAN (BC), PACMAN (BC+REINFORCE)    EmbodiedQA's PACMAN, as in Table 1
    ..., equal recurrent state            PACMAN whose planner state is as large as MIND's planner
                                          state and imagery state together
                                          (`agent.navigator.hidden` = navigator.hidden + imagery.hidden):
                                          does MIND win by imagination or by a larger state?
    random, oracle navigation             the walker and the expert, with the shared answerer

Every navigator reads one pretraining (perception, VAE, imagery model, answerer; `--pretrain RUN`
shares another experiment's). The claims: MIND against PACMAN, against its zeroed self and against
PACMAN with the equal state, after BC and after RL, on success, d_T and QA accuracy at every level
under each protocol; the report opens with a verdict line per comparison."""

from __future__ import annotations

from mindjax.experiments import common
from mindjax.experiments.common import (
    Experiment, budget, claims_markdown, compare, episode_file, summarise, write_report,
)
from mindjax.experiments.table1 import PROTOCOLS, TABLES, protocol_tables

LEVELS = ("T-10", "T-30", "T-50")
METRICS = (("success", True), ("d_T", False), ("accuracy", True))
ZEROED = ", imagination zeroed"
EQUAL = ", equal recurrent state"
# trained navigators: run name prefix -> (variant, stages, config overrides or "equal")
RUNS = {"mind": ("mind", ("bc", "a2c"), {}),
        "pacman": ("pacman", ("bc", "reinforce"), {}),
        "pacman-equal": ("pacman", ("bc", "reinforce"), "equal")}
# evaluated rows of trained navigators: name -> (run prefix, stage, imagination zeroed)
NAVIGATORS = {"MIND (BC)": ("mind", "bc", False),
              f"MIND (BC){ZEROED}": ("mind", "bc", True),
              "MIND (BC+A2C)": ("mind", "a2c", False),
              f"MIND (BC+A2C){ZEROED}": ("mind", "a2c", True),
              "PACMAN (BC)": ("pacman", "bc", False),
              f"PACMAN (BC){EQUAL}": ("pacman-equal", "bc", False),
              "PACMAN (BC+REINFORCE)": ("pacman", "reinforce", False),
              f"PACMAN (BC+REINFORCE){EQUAL}": ("pacman-equal", "reinforce", False)}
WALKERS = {"random": ("random", False), "oracle navigation": ("expert", True)}  # driver, once for all seeds
ROWS = (*NAVIGATORS, *WALKERS)
# (MIND row, the rows it is compared with), after BC and after RL
COMPARISONS = (("MIND (BC)", ("PACMAN (BC)", f"MIND (BC){ZEROED}", f"PACMAN (BC){EQUAL}")),
               ("MIND (BC+A2C)", ("PACMAN (BC+REINFORCE)", f"MIND (BC+A2C){ZEROED}", f"PACMAN (BC+REINFORCE){EQUAL}")))


def equal_state(exp: Experiment) -> dict:
    """The override that gives PACMAN's planner MIND's planner and imagery state together."""
    mind = exp.config("mind").agent
    return {"agent.navigator.hidden": mind.navigator.hidden + mind.imagery.hidden}


def _evaluate_rows(exp: Experiment, spawn_heading: str) -> dict:
    rows = {k: [] for k in ROWS}
    for name, (driver, once) in WALKERS.items():
        for seed in exp.budget.seeds[:1] if once else exp.budget.seeds:
            rows[name].append(exp.evaluate("pretrain", driver=driver, seed=seed, spawn_heading=spawn_heading))
    for name, (prefix, stage, zeroed) in NAVIGATORS.items():
        for seed in exp.budget.seeds:
            rows[name].append(exp.evaluate(f"{prefix}-s{seed}", stage, seed=seed, spawn_heading=spawn_heading,
                                           zero_imagination=zeroed))
    return rows


def _claims(records: dict) -> list:
    claims = []
    for field, heading in PROTOCOLS.items():
        rows = records[field]
        for mind, others in COMPARISONS:
            for other in others:
                for metric, higher in METRICS:
                    for lv in LEVELS:
                        better = "ends closer than" if metric == "d_T" else f"beats on {metric}"
                        c = compare(f"{heading} headings: {mind} {better} {other} at {lv}", mind, rows[mind], other,
                                    rows[other], metric, lv, higher_is_better=higher)
                        claims.append({**c, "protocol": field, "metric": metric, "level": lv})
    return claims


def verdict_lines(claims: list) -> list:
    """One line per comparison and protocol: how many of its claims (metric x level) each verdict got."""
    out = []
    for field, heading in PROTOCOLS.items():
        for mind, others in COMPARISONS:
            for other in others:
                mine = [c for c in claims if c["protocol"] == field and c["a_name"] == mind and c["b_name"] == other]
                counts = {v: sum(c["verdict"] == v for c in mine) for v in dict.fromkeys(c["verdict"] for c in mine)}
                said = ", ".join(f"{n} {v}" for v, n in counts.items())
                out.append(f"- {heading} headings, {mind} against {other}: {said} (of {len(mine)}: "
                           f"{', '.join(m for m, _ in METRICS)} at {', '.join(LEVELS)})")
    return out


def run(out: str, budget_name: str = "cpu", data=None, quiet=False, workers=2, pretrain=None, seeds=None,
        limit=None) -> dict:
    b = budget(budget_name, seeds or (None if budget_name == "smoke" else (0, 1, 2, 3, 4)), limit)
    exp = Experiment(out, b, data, quiet, workers, pretrain)
    exp.pretrain()
    equal = equal_state(exp)
    # one run name at a time over the seeds: the navigators of one config share one frozen-input cache
    for prefix, (variant, stages, extra) in RUNS.items():
        for seed in exp.budget.seeds:
            exp.train(f"{prefix}-s{seed}", variant, stages, seed, extra=equal if extra == "equal" else extra)
    records = {field: _evaluate_rows(exp, heading) for field, heading in PROTOCOLS.items()}
    claims = _claims(records)
    metrics = tuple(m for m, _ in TABLES)
    results = {"experiment": "mind_vs_pacman", "budget": exp.budget.name, "wall_s": exp.wall(), **exp.about(),
               "equal_state": equal,
               **{field: {k: [r["aggregate"] for r in v] for k, v in recs.items()} for field, recs in records.items()},
               "intervals": {field: summarise(recs, metrics) for field, recs in records.items()},
               "claims": claims, "verdicts": verdict_lines(claims), "episodes": episode_file(records)}
    exp.write("results.json", results)
    write_report(exp, "MIND against PACMAN, with the imagination and state-size controls", report_lines(results))
    return results


def report_lines(results: dict) -> list:
    return ["### Verdicts", "", *results["verdicts"], "", *protocol_tables(results["intervals"], ROWS),
            "### Claims", "", *claims_markdown(results["claims"])]


def main(argv=None):
    return common.main("mind_vs_pacman", run, __doc__, argv)


if __name__ == "__main__":
    main()
