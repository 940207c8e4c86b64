"""The reward ablation (the paper's Figure 5): MIND (BC+A2C) with all rewards, without r_p,
without r_m, without both, and MIND (BC), at T-10/30/50 on the test split, over seeds. Each
ablated agent starts from the same BC navigator as the full one."""

from __future__ import annotations

import os

from mindjax.experiments import common
from mindjax.experiments.common import (
    Experiment, budget, claims_markdown, compare, episode_file, in_order, summarise, table_markdown, write_report,
)

VARIANTS = {"MIND (BC+A2C)": (), "MIND (BC+A2C) -r_p": ("use_progressive",), "MIND (BC+A2C) -r_m": ("use_planned",),
            "MIND (BC+A2C) -r_p -r_m": ("use_progressive", "use_planned")}


METRICS = ("accuracy", "d_delta", "success", "d_T")
ROWS = ("MIND (BC)", *VARIANTS)


def run(out: str, budget_name: str = "cpu", data=None, quiet=False, workers=2, pretrain=None, seeds=None, limit=None) -> dict:
    exp = Experiment(out, budget(budget_name, seeds, limit), data, quiet, workers, pretrain)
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
    claims = []
    for m in ("accuracy", "d_delta"):
        claims.append(compare(f"C6: without r_p and r_m, A2C does worse than BC alone ({m}, all levels)", "MIND (BC)",
                              rows["MIND (BC)"], "MIND (BC+A2C) -r_p -r_m", rows["MIND (BC+A2C) -r_p -r_m"], m))
        claims.append(compare(f"C7: r_m helps more than r_p: -r_p beats -r_m ({m}, all levels)", "MIND (BC+A2C) -r_p",
                              rows["MIND (BC+A2C) -r_p"], "MIND (BC+A2C) -r_m", rows["MIND (BC+A2C) -r_m"], m))
        for name in list(VARIANTS)[1:]:
            claims.append(compare(f"all rewards beat {name} ({m}, all levels)", "MIND (BC+A2C)", rows["MIND (BC+A2C)"],
                                  name, rows[name], m))
    results = {"experiment": "ablation", "budget": exp.budget.name, "wall_s": exp.wall(), **exp.about(),
               "rows": {k: [r["aggregate"] for r in v] for k, v in rows.items()},
               "intervals": {"rows": summarise(rows, METRICS)}, "claims": claims,
               "episodes": episode_file({"rows": rows})}
    exp.write("results.json", results)
    _plot(os.path.join(exp.out, "ablation.png"), results["intervals"]["rows"])
    write_report(exp, "Reward ablation (Figure 5) on mindjax houses", report_lines(results))
    return results


def report_lines(results: dict, picture: str = "ablation.png") -> list:
    summary = results["intervals"]["rows"]
    lines = []
    for m, title in (("accuracy", "QA accuracy"), ("d_delta", "d_delta (m)"), ("success", "success"),
                     ("d_T", "d_T (m)")):
        lines += [f"#### {title}", "", *table_markdown(summary, (m,), order=ROWS), ""]
    return lines + ([f"![ablation]({picture})", ""] if picture else []) + [
        "### The paper's claims", "", *claims_markdown(results["claims"])]


def _plot(path, summary):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), dpi=110)
    names = in_order(summary, ROWS)
    for ax, m in zip(axes, ("accuracy", "d_delta")):
        for j, lv in enumerate(("T-10", "T-30", "T-50")):
            cells = [summary[n][lv][m] for n in names]
            mean = np.array([c["mean"] if c["mean"] is not None else np.nan for c in cells])
            lo = np.array([c["interval"][0] if c["interval"][0] is not None else np.nan for c in cells])
            hi = np.array([c["interval"][1] if c["interval"][1] is not None else np.nan for c in cells])
            ax.bar(np.arange(len(names)) + (j - 1) * 0.27, mean, 0.27, label=lv, capsize=2,
                   yerr=np.nan_to_num(np.stack([mean - lo, hi - mean])))
        ax.set_xticks(np.arange(len(names)))
        ax.set_xticklabels([n.replace("MIND (BC+A2C)", "A2C") for n in names], rotation=20, fontsize=7)
        ax.set_title(f"{m} (bars: 95% interval over questions and seeds)", fontsize=8)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None):
    return common.main("ablation", run, __doc__, argv)


if __name__ == "__main__":
    main()
