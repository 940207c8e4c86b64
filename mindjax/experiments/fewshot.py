"""Few-shot navigation (the paper's Figure 4) and learning curves (Figure 6).

The MIND module and the answerer are pretrained on the train split only (never on val/test
houses); MIND and PACMAN navigators are then trained (BC, then A2C) on the first N questions of
the validation split, for N in the budget's sizes (50, 100, 200, 400), and compared on test.
The learning curves are the A2C stage's logged return and answer accuracy of the largest N."""

from __future__ import annotations

import os

from mindjax.experiments import common
from mindjax.experiments.common import (
    Experiment, budget, claims_markdown, compare, mean_std, write_report,
)

METHODS = {"PACMAN (BC+A2C)": "pacman", "MIND (BC+A2C)": "mind"}


def run(out: str, budget_name: str = "cpu", data=None, quiet=False, workers=2, pretrain=None) -> dict:
    from mindjax.train.runs import RunDir
    from mindjax.viz import plot_fewshot, plot_learning_curves

    exp = Experiment(out, budget(budget_name), data, quiet, workers, pretrain)
    exp.pretrain()
    available = len(exp.ds["val"])
    sizes = [n for n in exp.budget.fewshot_sizes if n <= available]
    skipped = [n for n in exp.budget.fewshot_sizes if n > available]
    results = {m: {n: [] for n in sizes} for m in METHODS}
    dd = {m: {n: [] for n in sizes} for m in METHODS}
    curves = {}
    for n in sizes:
        extra = {f"{s}.split": "val" for s in ("bc", "a2c")} | {f"{s}.questions": n for s in ("bc", "a2c")}
        for method, variant in METHODS.items():
            for seed in exp.budget.seeds:
                name = f"{variant}-val{n}-s{seed}"
                exp.train(name, variant, ("bc", "a2c"), seed, extra=extra)
                agg = exp.evaluate(name, "a2c", seed=seed)
                results[method][n].append(agg["all"]["accuracy"])
                dd[method][n].append(agg["all"]["d_delta"])
                if n == sizes[-1] and seed == exp.budget.seeds[0]:
                    curves[method] = RunDir(exp.run(name), {}, True).read_metrics("a2c")
    claims = []
    for n in sizes:
        for label, table in (("accuracy", results), ("d_delta", dd)):
            claims.append(compare(f"with {n} validation questions, MIND beats PACMAN ({label}, all levels)",
                                  "MIND", mean_std(table["MIND (BC+A2C)"][n]), "PACMAN",
                                  mean_std(table["PACMAN (BC+A2C)"][n])))
    if sizes:
        plot_fewshot(os.path.join(exp.out, "fewshot_accuracy.png"), results, "accuracy", ylabel="QA accuracy (test)")
        plot_fewshot(os.path.join(exp.out, "fewshot_d_delta.png"), dd, "d_delta", ylabel="d_delta (m, test)")
        plot_learning_curves(os.path.join(exp.out, "learning_curves.png"), curves,
                             metrics=("return", "answer_accuracy", "d_delta"), stage="a2c",
                             title=f"A2C on {sizes[-1]} validation questions (seed {exp.budget.seeds[0]})", smooth=5)
    out_res = {"accuracy": results, "d_delta": dd, "sizes": sizes, "skipped_sizes": skipped,
               "val_questions": available, "claims": claims, "budget": exp.budget.name, "wall_s": exp.wall()}
    exp.write("results.json", out_res)
    rows = ["| N | " + " | ".join(f"{m} accuracy | {m} d_delta" for m in METHODS) + " |",
            "|---|" + "---|---|" * len(METHODS)]
    from mindjax.experiments.common import fmt
    for n in sizes:
        rows.append(f"| {n} | " + " | ".join(f"{fmt(mean_std(results[m][n]))} | {fmt(mean_std(dd[m][n]))}"
                                             for m in METHODS) + " |")
    lines = ["## Test metrics vs validation questions trained on", "", *rows, "",
             *([f"Skipped sizes {skipped}: the validation split holds only {available} questions.", ""]
               if skipped else []),
             "![accuracy](fewshot_accuracy.png)", "![d_delta](fewshot_d_delta.png)", "",
             "## Learning curves (Figure 6)", "", "![curves](learning_curves.png)", "",
             "## The paper's claims", "", *claims_markdown(claims)]
    write_report(exp, "Few-shot navigation (Figures 4 and 6) on mindjax houses", lines)
    return out_res


def main(argv=None):
    return common.main("fewshot", run, __doc__, argv)


if __name__ == "__main__":
    main()
