"""The paper's Table 1 on mindjax houses: navigation d_delta and QA accuracy at T-10/30/50 on
the test split, mean ± std over seeds, for

    Blindfold              question-only answerer (bag of words), blind navigator (BC)
    PACMAN (BC)            PACMAN (BC+DAgger)   PACMAN (BC+REINFORCE)    PACMAN (BC+A2C)
    MIND (BC)              MIND (BC+DAgger)     MIND (BC+A2C)
    forward-only, random   scripted navigators with MIND's answerer (Wijmans et al. 2019)
    oracle navigation      the expert walks, MIND's pretrained answerer answers: the ceiling

One shared pretraining run (perception, VAE, imagery model, QA, seed 0) feeds every navigator;
navigators are trained per seed. DAgger (imitation on the navigator's own rollouts, relabelled by
the corrective walker: `mindjax.train.dagger`) is not in the paper; its rows show what imitation
reaches once it sees the states its own errors lead to. The RL rows start from bc, as the paper's."""

from __future__ import annotations

import os

from mindjax.experiments import common
from mindjax.experiments.common import (
    Experiment, budget, claims_markdown, compare, over_seeds, table_markdown, write_report,
)

LEVELS_CLAIMED = ("T-10", "T-30")


def run(out: str, budget_name: str = "cpu", data=None, quiet=False, workers=2, pretrain=None) -> dict:
    exp = Experiment(out, budget(budget_name), data, quiet, workers, pretrain)
    exp.pretrain()
    rows = {k: [] for k in ("Blindfold", "PACMAN (BC)", "PACMAN (BC+DAgger)", "PACMAN (BC+REINFORCE)",
                            "PACMAN (BC+A2C)", "MIND (BC)", "MIND (BC+DAgger)", "MIND (BC+A2C)", "forward-only",
                            "random", "oracle navigation (expert + QA)")}
    # the ceiling: the shared pretraining's answerer behind the dataset's expert (no navigator trained)
    rows["oracle navigation (expert + QA)"].append(exp.evaluate("pretrain", driver="expert"))
    for seed in exp.budget.seeds:
        blind = exp.train(f"blindfold-s{seed}", "blindfold", ("qa", "bc"), seed)
        pac = exp.train(f"pacman-s{seed}", "pacman", ("bc", "dagger", "reinforce", "a2c"), seed)
        mind = exp.train(f"mind-s{seed}", "mind", ("bc", "dagger", "a2c"), seed)
        rows["Blindfold"].append(exp.evaluate(os.path.basename(blind), "bc", seed=seed))
        rows["PACMAN (BC)"].append(exp.evaluate(os.path.basename(pac), "bc", seed=seed))
        rows["PACMAN (BC+DAgger)"].append(exp.evaluate(os.path.basename(pac), "dagger", seed=seed))
        rows["PACMAN (BC+REINFORCE)"].append(exp.evaluate(os.path.basename(pac), "reinforce", seed=seed))
        rows["PACMAN (BC+A2C)"].append(exp.evaluate(os.path.basename(pac), "a2c", seed=seed))
        rows["MIND (BC)"].append(exp.evaluate(os.path.basename(mind), "bc", seed=seed))
        rows["MIND (BC+DAgger)"].append(exp.evaluate(os.path.basename(mind), "dagger", seed=seed))
        rows["MIND (BC+A2C)"].append(exp.evaluate(os.path.basename(mind), "a2c", seed=seed))
        rows["forward-only"].append(exp.evaluate(os.path.basename(mind), "bc", driver="forward", seed=seed))
        rows["random"].append(exp.evaluate(os.path.basename(mind), "bc", driver="random", seed=seed))

    g = lambda row, m, lv: over_seeds(rows[row], m, lv)  # noqa: E731
    claims = []
    for lv in LEVELS_CLAIMED:
        for base in ("PACMAN (BC+REINFORCE)", "PACMAN (BC+A2C)"):
            claims.append(compare(f"MIND (BC+A2C) has a better d_delta than {base} at {lv}",
                                  "MIND (BC+A2C)", g("MIND (BC+A2C)", "d_delta", lv), base, g(base, "d_delta", lv)))
    for lv in ("T-10", "T-30", "T-50"):
        claims.append(compare(f"MIND (BC+A2C) answers better than PACMAN (BC+REINFORCE) at {lv}", "MIND (BC+A2C)",
                              g("MIND (BC+A2C)", "accuracy", lv), "PACMAN (BC+REINFORCE)",
                              g("PACMAN (BC+REINFORCE)", "accuracy", lv)))
    claims.append(compare("MIND (BC) has a better d_delta than PACMAN (BC+REINFORCE) (all levels)", "MIND (BC)",
                          g("MIND (BC)", "d_delta", "all"), "PACMAN (BC+REINFORCE)",
                          g("PACMAN (BC+REINFORCE)", "d_delta", "all")))
    claims.append(compare("RL fine-tuning boosts answering: MIND (BC+A2C) vs MIND (BC) (all levels)", "MIND (BC+A2C)",
                          g("MIND (BC+A2C)", "accuracy", "all"), "MIND (BC)", g("MIND (BC)", "accuracy", "all")))
    for scripted in ("forward-only", "random"):
        claims.append(compare(f"MIND (BC+A2C) navigates better than the {scripted} baseline (d_T, all levels)",
                              "MIND (BC+A2C)", g("MIND (BC+A2C)", "d_T", "all"), scripted, g(scripted, "d_T", "all"),
                              higher_is_better=False))
    results = {"rows": rows, "claims": claims, "budget": exp.budget.name, "wall_s": exp.wall()}
    exp.write("results.json", results)
    lines = ["## Navigation: d_delta (m, higher is better)", "", *table_markdown(rows, ("d_delta",)), "",
             "## Navigation: d_T (m, lower is better)", "", *table_markdown(rows, ("d_T",)), "",
             "## Navigation: stop rate (episodes the navigator ended itself)", "", *table_markdown(rows, ("stop",)), "",
             "## QA accuracy", "", *table_markdown(rows, ("accuracy",)), "",
             "## The paper's claims", "", *claims_markdown(claims), "",
             "One pretraining run (seed 0) is shared by every navigator; the ± is the standard deviation "
             "over the navigator seeds."]
    write_report(exp, "Table 1 on mindjax houses", lines)
    return results


def main(argv=None):
    return common.main("table1", run, __doc__, argv)


if __name__ == "__main__":
    main()
