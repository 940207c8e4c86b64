"""The reward ablation (the paper's Figure 5): MIND (BC+A2C) with all rewards, without r_p,
without r_m, without both, and MIND (BC), at T-10/30/50 on the test split, over seeds. Each
ablated agent starts from the same BC navigator as the full one."""

from __future__ import annotations

import os

from mindjax.experiments import common
from mindjax.experiments.common import (
    Experiment, budget, claims_markdown, compare, over_seeds, table_markdown, write_report,
)

VARIANTS = {"MIND (BC+A2C)": (), "MIND (BC+A2C) -r_p": ("use_progressive",), "MIND (BC+A2C) -r_m": ("use_planned",),
            "MIND (BC+A2C) -r_p -r_m": ("use_progressive", "use_planned")}


def run(out: str, budget_name: str = "cpu", data=None, quiet=False, workers=2, pretrain=None) -> dict:
    exp = Experiment(out, budget(budget_name), data, quiet, workers, pretrain)
    exp.pretrain()
    rows = {"MIND (BC)": [], **{k: [] for k in VARIANTS}}
    for seed in exp.budget.seeds:
        bc_run = f"mind-s{seed}"
        exp.train(bc_run, "mind", ("bc",), seed)
        rows["MIND (BC)"].append(exp.evaluate(bc_run, "bc", seed=seed))
        for name, off in VARIANTS.items():
            tag = "full" if not off else "-".join(o.replace("use_", "no_") for o in off)
            run_name = f"mind-a2c-{tag}-s{seed}"
            extra = {f"a2c.rewards.{o}": False for o in off}
            exp.train(run_name, "mind", ("a2c",), seed, extra=extra, init_from=bc_run)
            rows[name].append(exp.evaluate(run_name, "a2c", seed=seed))
    g = lambda row, m: over_seeds(rows[row], m, "all")  # noqa: E731
    claims = []
    for m in ("accuracy", "d_delta"):
        claims.append(compare(f"without r_p and r_m, A2C does worse than BC alone ({m}, all levels)", "MIND (BC)",
                              g("MIND (BC)", m), "MIND (BC+A2C) -r_p -r_m", g("MIND (BC+A2C) -r_p -r_m", m)))
        claims.append(compare(f"r_m helps more than r_p: -r_p beats -r_m ({m}, all levels)", "MIND (BC+A2C) -r_p",
                              g("MIND (BC+A2C) -r_p", m), "MIND (BC+A2C) -r_m", g("MIND (BC+A2C) -r_m", m)))
        for name in list(VARIANTS)[1:]:
            claims.append(compare(f"all rewards beat {name} ({m}, all levels)", "MIND (BC+A2C)", g("MIND (BC+A2C)", m),
                                  name, g(name, m)))
    results = {"rows": rows, "claims": claims, "budget": exp.budget.name, "wall_s": exp.wall()}
    exp.write("results.json", results)
    _plot(exp, rows)
    lines = ["## QA accuracy", "", *table_markdown(rows, ("accuracy",)), "",
             "## d_delta (m)", "", *table_markdown(rows, ("d_delta",)), "", "![ablation](ablation.png)", "",
             "## The paper's claims", "", *claims_markdown(claims)]
    write_report(exp, "Reward ablation (Figure 5) on mindjax houses", lines)
    return results


def _plot(exp, rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), dpi=110)
    names = list(rows)
    for ax, m in zip(axes, ("accuracy", "d_delta")):
        for j, lv in enumerate(("T-10", "T-30", "T-50")):
            ms = [over_seeds(rows[n], m, lv) for n in names]
            mean = [x["mean"] if x["mean"] is not None else np.nan for x in ms]
            std = [x["std"] if x["std"] is not None else 0.0 for x in ms]
            ax.bar(np.arange(len(names)) + (j - 1) * 0.27, mean, 0.27, yerr=std, label=lv, capsize=2)
        ax.set_xticks(np.arange(len(names)))
        ax.set_xticklabels([n.replace("MIND (BC+A2C)", "A2C") for n in names], rotation=20, fontsize=7)
        ax.set_title(m)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(exp.out, "ablation.png"))
    plt.close(fig)


def main(argv=None):
    return common.main("ablation", run, __doc__, argv)


if __name__ == "__main__":
    main()
