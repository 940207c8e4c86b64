"""Few-shot navigation (the paper's Figure 4) and learning curves (Figure 6).

The MIND module and the answerer are pretrained on the train split only (never on val/test
houses); MIND and PACMAN navigators are then trained (BC, then A2C) on the first N questions of
the validation split, for N in the budget's sizes (50, 100, 200, 400), and compared on test.
The learning curves are the A2C stage's logged return and answer accuracy of the largest N."""

from __future__ import annotations

import os

from mindjax.experiments import common
from mindjax.experiments.common import (
    Experiment, budget, claims_markdown, compare, episode_file, summarise, write_report,
)

METHODS = {"PACMAN (BC+A2C)": "pacman", "MIND (BC+A2C)": "mind"}
METRICS = ("accuracy", "d_delta", "success", "d_T")


def run(out: str, budget_name: str = "cpu", data=None, quiet=False, workers=2, pretrain=None, seeds=None, limit=None) -> dict:
    from mindjax.train.runs import RunDir
    from mindjax.viz import plot_fewshot, plot_learning_curves

    exp = Experiment(out, budget(budget_name, seeds, limit), data, quiet, workers, pretrain)
    exp.pretrain()
    available = len(exp.ds["val"])
    sizes = [n for n in exp.budget.fewshot_sizes if n <= available]
    skipped = [n for n in exp.budget.fewshot_sizes if n > available]
    records = {str(n): {m: [] for m in METHODS} for n in sizes}
    curves = {}
    for n in sizes:
        extra = {f"{s}.split": "val" for s in ("bc", "a2c")} | {f"{s}.questions": n for s in ("bc", "a2c")}
        for method, variant in METHODS.items():
            for seed in exp.budget.seeds:
                name = f"{variant}-val{n}-s{seed}"
                exp.train(name, variant, ("bc", "a2c"), seed, extra=extra)
                records[str(n)][method].append(exp.evaluate(name, "a2c", seed=seed))
                if n == sizes[-1] and seed == exp.budget.seeds[0]:
                    curves[method] = RunDir(exp.run(name), {}, True).read_metrics("a2c")
    claims = []
    for n in sizes:
        for m in ("accuracy", "d_delta"):
            claims.append(compare(f"C8: with {n} validation questions, MIND beats PACMAN ({m}, all levels)", "MIND",
                                  records[str(n)]["MIND (BC+A2C)"], "PACMAN", records[str(n)]["PACMAN (BC+A2C)"], m))
    intervals = {str(n): summarise(records[str(n)], METRICS, ("all",)) for n in sizes}
    if sizes:
        for m, label in (("accuracy", "QA accuracy (test)"), ("d_delta", "d_delta (m, test)")):
            table = {meth: {n: intervals[str(n)][meth]["all"][m] for n in sizes} for meth in METHODS}
            plot_fewshot(os.path.join(exp.out, f"fewshot_{m}.png"), table, m, ylabel=label)
        plot_learning_curves(os.path.join(exp.out, "learning_curves.png"), curves,
                             metrics=("return", "answer_accuracy", "d_delta"), stage="a2c",
                             title=f"A2C on {sizes[-1]} validation questions (seed {exp.budget.seeds[0]})", smooth=5)
    out_res = {"experiment": "fewshot", "budget": exp.budget.name, "wall_s": exp.wall(), **exp.about(),
               "sizes": sizes, "skipped_sizes": skipped, "val_questions": available,
               "rows": {str(n): {m: [r["aggregate"] for r in recs] for m, recs in records[str(n)].items()}
                        for n in sizes},
               "intervals": intervals, "claims": claims,
               "episodes": episode_file({str(n): records[str(n)] for n in sizes}) if sizes else {}}
    exp.write("results.json", out_res)
    write_report(exp, "Few-shot navigation (Figures 4 and 6) on mindjax houses", report_lines(out_res))
    return out_res


def report_lines(results: dict, pictures: bool = True) -> list:
    from mindjax.eval.intervals import fmt_interval

    rows = ["| N | " + " | ".join(f"{m} {k}" for m in METHODS for k in METRICS) + " |",
            "|---|" + "---|" * (len(METHODS) * len(METRICS))]
    for n in results["sizes"]:
        cells = [results["intervals"][str(n)][m]["all"][k] for m in METHODS for k in METRICS]
        rows.append(f"| {n} | " + " | ".join(fmt_interval(c["mean"], c["interval"], 2) for c in cells) + " |")
    skipped, available = results["skipped_sizes"], results["val_questions"]
    return ["#### Test metrics (all levels) vs validation questions trained on", "", *rows, "",
            *([f"Skipped sizes {skipped}: the validation split holds only {available} questions.", ""]
              if skipped else []),
            *(["![accuracy](fewshot_accuracy.png)", "![d_delta](fewshot_d_delta.png)", "",
               "#### Learning curves (Figure 6)", "", "![curves](learning_curves.png)", ""] if pictures else []),
            "### The paper's claims", "", *claims_markdown(results["claims"])]


def main(argv=None):
    return common.main("fewshot", run, __doc__, argv)


if __name__ == "__main__":
    main()
