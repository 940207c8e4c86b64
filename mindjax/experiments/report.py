"""The results pages, written from committed result files only.

    python experiments/report.py --add runs/table1-cpu   # copy a finished experiment's results.json in
    python experiments/report.py                          # write docs/results.md and README.md's table
    python experiments/report.py --check                  # exit 1 when either differs from the files

Each experiment (`table1`, `ablation`, `fewshot`, `levers`, `mind_vs_pacman`) writes OUT/results.json; its committed copy is
docs/results/<experiment>.json. Every figure of docs/results.md and of the README's results table
is formatted here from those files, by the experiment's own `report_lines`, so no figure in the
docs is typed by hand and a test (`--check`) fails when one drifts from the files.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import sys

from mindjax.experiments import ablation, fewshot, levers, mind_vs_pacman, table1
from mindjax.experiments.common import in_order

EXPERIMENTS = {"table1": table1, "ablation": ablation, "fewshot": fewshot, "levers": levers,
               "mind_vs_pacman": mind_vs_pacman}
COMMANDS = {"table1": "python experiments/table1.py --budget cpu",
            "ablation": "python experiments/ablation.py --budget cpu --pretrain RUN/pretrain",
            "fewshot": "python experiments/fewshot.py --budget cpu --pretrain RUN/pretrain",
            "levers": "python experiments/levers.py --budget cpu",
            "mind_vs_pacman": "python experiments/mind_vs_pacman.py --budget cpu --pretrain RUN/pretrain"}
TITLES = {"table1": "Table 1: navigation and answering on held-out houses",
          "ablation": "The reward ablation (Figure 5)",
          "fewshot": "Few-shot navigation (Figures 4 and 6)",
          "levers": "What moves navigation: each lever alone against PACMAN (BC)",
          "mind_vs_pacman": "MIND against PACMAN, with the imagination and state-size controls"}
README_BEGIN, README_END = "<!-- results:table1 (written by experiments/report.py) -->", "<!-- /results:table1 -->"


def root_of_checkout() -> str:
    return os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


def load_results(root: str) -> dict:
    """{experiment: results} of the committed files under ROOT/docs/results/ (absent ones left out)."""
    out = {}
    for name in EXPERIMENTS:
        p = os.path.join(root, "docs", "results", f"{name}.json")
        if os.path.isfile(p):
            with open(p) as f:
                res = json.load(f)
            if res.get("experiment") != name:
                raise ValueError(f"{p!r} holds the results of {res.get('experiment')!r}, not {name!r}")
            out[name] = res
    return out


def _setting(res: dict) -> str:
    d = res.get("dataset", {})
    q = "every test question" if res.get("eval_limit") is None else f"{res['eval_limit']} test questions"
    return (f"Budget `{res['budget']}`, dataset preset `{d.get('preset')}` (seed {d.get('seed')}, "
            f"{d.get('test_questions')} test questions), navigator seeds {res.get('seeds')}, {q} at T-10/30/50, at "
            f"most {res.get('eval_max_actions')} actions, success radius {res.get('success_radius')} m; "
            f"the invocation that wrote it took {res['wall_s'] / 60:.0f} minutes (runs it found finished "
            f"are reused, not retrained).")


def results_page(results: dict) -> str:
    lines = ["# Results", "",
             "Written by `python experiments/report.py` from the committed result files in `docs/results/`; "
             "do not edit by hand (`python experiments/report.py --check` is part of the test suite).", ""]
    for name, module in EXPERIMENTS.items():
        lines += [f"## {TITLES[name]}", ""]
        if name not in results:
            lines += [f"Not run on the current code yet: `{COMMANDS[name]}`, then "
                      f"`python experiments/report.py --add OUT`.", ""]
            continue
        res = results[name]
        body = (module.report_lines(res, None) if name == "ablation" else
                module.report_lines(res, False) if name == "fewshot" else module.report_lines(res))
        lines += [_setting(res), "", *body, ""]
    return "\n".join(lines).rstrip() + "\n"


def readme_table(results: dict) -> str:
    """The README's one results table: Table 1's success under both headings, d_T and QA accuracy."""
    from mindjax.eval.intervals import fmt_interval

    if "table1" not in results:
        return "No Table 1 result is committed yet (`python experiments/report.py --add OUT`).\n"
    res = results["table1"]
    cells = res["intervals"]
    head = ("| navigator | success T-10 | T-30 | T-50 | success, random heading T-10 | T-30 | T-50 | d_T (m, all) "
            "| QA accuracy (all) |")
    out = [head, "|---" * 9 + "|"]
    for row in in_order(cells["rows"], table1.ROWS):
        e, r = cells["rows"][row], cells["rows_random_heading"][row]
        vals = [e[lv]["success"] for lv in ("T-10", "T-30", "T-50")] + \
               [r[lv]["success"] for lv in ("T-10", "T-30", "T-50")] + [e["all"]["d_T"], e["all"]["accuracy"]]
        out.append(f"| {row} | " + " | ".join(fmt_interval(c["mean"], c["interval"], 2) for c in vals) + " |")
    return "\n".join(["", _setting(res) + " Mean [95% interval over questions and seeds]; "
                      "every table and claim: [docs/results.md](docs/results.md).", "", *out, ""])


def readme_with_table(readme: str, results: dict) -> str:
    if README_BEGIN not in readme or README_END not in readme:
        raise ValueError(f"README.md has no results block ({README_BEGIN} ... {README_END})")
    head, rest = readme.split(README_BEGIN, 1)
    _, tail = rest.split(README_END, 1)
    return head + README_BEGIN + "\n" + readme_table(results) + README_END + tail


def expected_files(root: str) -> dict:
    """{path: the text it must hold} for docs/results.md and README.md."""
    results = load_results(root)
    readme = os.path.join(root, "README.md")
    with open(readme) as f:
        text = f.read()
    return {os.path.join(root, "docs", "results.md"): results_page(results), readme: readme_with_table(text, results)}


def stale(root: str) -> list:
    """The files whose text differs from what the committed results give."""
    out = []
    for path, want in expected_files(root).items():
        have = open(path).read() if os.path.isfile(path) else None
        if have != want:
            out.append(path)
    return out


def add(root: str, run_dir: str) -> str:
    """Commit RUN_DIR/results.json as docs/results/<experiment>.json, all but its per-episode values,
    which go beside it, compact and gzipped, as <experiment>-episodes.json.gz (`load_episodes`)."""
    src = os.path.join(run_dir, "results.json")
    if not os.path.isfile(src):
        raise ValueError(f"--add {run_dir!r}: no results.json (has the experiment finished?)")
    with open(src) as f:
        res = json.load(f)
    name = res.get("experiment")
    if name not in EXPERIMENTS:
        raise ValueError(f"--add {run_dir!r}: results.json names no known experiment ({name!r}; "
                         f"known: {', '.join(EXPERIMENTS)})")
    folder = os.path.join(root, "docs", "results")
    os.makedirs(folder, exist_ok=True)
    episodes = res.pop("episodes", None)
    dst = os.path.join(folder, f"{name}.json")
    if episodes is not None:
        with gzip.open(os.path.join(folder, f"{name}-episodes.json.gz.tmp"), "wt") as f:
            json.dump(episodes, f, separators=(",", ":"))
        os.replace(os.path.join(folder, f"{name}-episodes.json.gz.tmp"), os.path.join(folder, f"{name}-episodes.json.gz"))
    with open(dst + ".tmp", "w") as f:
        json.dump(res, f, indent=1, sort_keys=True)
    os.replace(dst + ".tmp", dst)
    return dst


def load_episodes(root: str, name: str) -> dict:
    """The per-episode values of a committed experiment (`mindjax.experiments.common.episode_file`'s
    layout: read rows back with `records_from_file`)."""
    with gzip.open(os.path.join(root, "docs", "results", f"{name}-episodes.json.gz"), "rt") as f:
        return json.load(f)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="exit 1 when docs/results.md or README.md's table is stale")
    ap.add_argument("--add", nargs="+", default=[], metavar="OUT", help="experiment folders whose results to commit")
    ap.add_argument("--root", default=root_of_checkout(), help="the checkout (default: this one)")
    args = ap.parse_args(argv)
    try:
        if args.check:
            bad = stale(args.root)
            for p in bad:
                print(f"stale: {os.path.relpath(p, args.root)} differs from what docs/results/*.json give "
                      f"(run `python experiments/report.py`)", file=sys.stderr)
            return 1 if bad else 0
        for d in args.add:
            print(f"added {add(args.root, d)}")
        for path, text in expected_files(args.root).items():
            with open(path + ".tmp", "w") as f:
                f.write(text)
            os.replace(path + ".tmp", path)
            print(f"wrote {path}")
    except ValueError as e:
        print(f"report: error: {e}", file=sys.stderr)
        return 2
    return 0
