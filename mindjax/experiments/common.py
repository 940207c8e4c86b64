"""What the experiments share: budgets, the dataset, training a navigator run, evaluating it,
mean +- std over seeds, and the report with one line per claim of the paper.

Every experiment writes one folder:

    OUT/data/                 the dataset (or --data DIR is used as it is)
    OUT/pretrain/             perception, vae, imagery, qa (the MIND module and the answerer),
                              trained once on the train split and shared by every navigator
                              (with --pretrain RUN: RUN's are used instead, read only, and
                              OUT/pretrain/ holds only the oracle's evaluation)
    OUT/<variant>-s<seed>/    navigator runs (bc, then a2c / reinforce), `--from pretrain`
    OUT/results.json          every number the report shows
    OUT/report.md, *.png      the table, the claims, the pictures

A finished run is reused when the experiment is started again (runs resume), so an interrupted
experiment continues where it stopped.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from typing import Any, Optional, Sequence

import numpy as np

from mindjax.eval.metrics import LEVELS
from mindjax.train.registry import PRETRAIN_STAGES, STAGES, stage_steps


@dataclasses.dataclass(frozen=True)
class Budget:
    name: str
    preset: str  # dataset preset generated when --data is not given
    size: str  # agent sizes: "small" | "paper"
    seeds: tuple[int, ...]
    steps: dict  # stage -> updates
    overrides: dict  # dotted config overrides for every run
    eval_max_actions: int
    eval_limit: Optional[int]  # questions of the test split evaluated, evenly spaced (None: all)
    eval_batch: int
    fewshot_sizes: tuple[int, ...]


BUDGETS = {
    # the test suite's: every code path once, in a minute or two
    "smoke": Budget("smoke", "tiny", "small", (0, 1),
                    stage_steps({s: 2 for s in STAGES}),
                    # RL as the test suite's fixture run trains it (tests/train_helpers.py), so that the
                    # smoke tests' MIND a2c is the program that run compiled (JAX's persistent cache)
                    {"a2c.max_actions": 12, "reinforce.max_actions": 12, "a2c.lr": 1e-3, "reinforce.lr": 1e-3,
                     "bc.window": 8, "dagger.max_actions": 12, "dagger.window": 8, "dagger.lr": 1e-3,
                     **{f"{s}.batch_size": 4 for s in STAGES},
                     # every update's metrics in metrics.jsonl (the suite reads them)
                     **{f"{s}.log_every": 1 for s in STAGES},
                     "imagery.window": 8,
                     # two updates read far fewer frames than the split's paths hold: render them instead
                     "bc.cache": False, "imagery.cache": False, "dagger.cache": False},
                    eval_max_actions=10, eval_limit=4, eval_batch=4, fewshot_sizes=(8, 16)),
    # the default: the small preset and models, 3 seeds, sized for a 2-core CPU (timings: docs/log.md).
    # Why its settings (the measurements: docs/log.md):
    # - vae 5,000 updates: with fewer its reconstructions stay the mean colours, with these they show
    #   the walls', floor's and objects' colours;
    # - RL spawns at every evaluation level (the config's default) in episodes of 60 actions: trained
    #   on near spawns in short episodes the navigators learn to stop early and lose d_T at T-50;
    # - a2c's value loss weighs 0.05, not 0.5: Adam makes the value head's own step blind to that
    #   weight, so what it sets is how hard the critic's regression pulls on the planner it shares
    #   with the policy, and at 0.5 a2c falls behind bc;
    # - DAgger rolls out from the T-10 spawns only: from every level its navigators do no better than
    #   the random walker at T-10;
    # - perception and qa train their stages' own budgets (1,500 updates; 6,000 with early stopping
    #   on val, about 5 minutes together): at 600 each the answerer behind oracle navigation reaches
    #   about half the held-out accuracy that these budgets give, capping every QA column.
    "cpu": Budget("cpu", "small", "small", (0, 1, 2),
                  stage_steps({"vae": 5000, "imagery": 400, "bc": 800, "a2c": 150,
                               "reinforce": 150, "dagger": 200}),
                  {"vae.lr": 1e-3, "imagery.lr": 1e-3, "bc.master_accuracy": 0.8, "bc.level_patience": 3,
                   "a2c.max_actions": 60, "reinforce.max_actions": 60, "a2c.batch_size": 16,
                   "reinforce.batch_size": 16, "a2c.value_coef": 0.05,
                   "dagger.max_actions": 60, "dagger.batch_size": 16, "dagger.spawn_levels": ["T-10"]},
                  eval_max_actions=100, eval_limit=None, eval_batch=64, fewshot_sizes=(50, 100, 200, 400)),
    # the paper's scale: its preset, its model sizes, long schedules (accelerators)
    "full": Budget("full", "paper", "paper", (0, 1, 2),
                   stage_steps({"perception": 20000, "vae": 20000, "imagery": 20000, "qa": 10000, "bc": 20000,
                                "a2c": 20000, "reinforce": 20000, "dagger": 5000}),
                   {"bc.window": 100, "a2c.max_actions": 100, "reinforce.max_actions": 100, "bc.batch_size": 20,
                    "a2c.batch_size": 20, "dagger.max_actions": 100, "dagger.window": 100, "dagger.batch_size": 20},
                   eval_max_actions=100, eval_limit=None, eval_batch=32, fewshot_sizes=(50, 100, 200, 400)),
}


def budget(name: str, seeds: Optional[Sequence[int]] = None, limit: Optional[int] = None) -> Budget:
    """The budget `name`, with its navigator seeds replaced by `seeds` (--seeds) and its evaluation
    by `limit` test questions evenly spaced over the split (--limit), when given."""
    if name not in BUDGETS:
        raise ValueError(f"--budget: must be one of {list(BUDGETS)} (got {name!r})")
    b = BUDGETS[name]
    if seeds is not None:
        seeds = tuple(seeds)
        if not seeds or len(set(seeds)) != len(seeds) or any(not isinstance(s, int) or s < 0 for s in seeds):
            raise ValueError(f"--seeds: must be distinct non-negative integers (got {list(seeds)})")
        b = dataclasses.replace(b, seeds=seeds)
    if limit is not None:
        if not isinstance(limit, int) or limit <= 0:
            raise ValueError(f"--limit: must be a positive number of test questions (got {limit!r})")
        b = dataclasses.replace(b, eval_limit=limit)
    return b


class Experiment:
    """One experiment folder: the dataset, the shared pretraining run, navigator runs, results."""

    def __init__(self, out: str, budget: Budget, data: Optional[str] = None, quiet: bool = False,
                 workers: int = 2, pretrain: Optional[str] = None):
        from mindjax.train.runs import fresh_run_dir

        self.out = os.path.abspath(out)
        self.budget = budget
        self.quiet = quiet
        self.t0 = time.monotonic()
        # a finished pretraining run of another experiment (or `mindjax train`) to share, read only
        self.pretrain_from = os.path.abspath(pretrain) if pretrain else None
        if self.pretrain_from:
            _check_pretrain_run(self.pretrain_from)
        meta = os.path.join(self.out, "experiment.json")
        record = {"budget": budget.name, "data": os.path.abspath(data) if data else None,
                  "pretrain": self.pretrain_from}
        if os.path.isfile(meta):  # the same experiment started again: continue it
            with open(meta) as f:
                saved = json.load(f)
            saved.setdefault("pretrain", None)
            if saved != record:
                raise ValueError(f"{self.out!r} holds an experiment with budget {saved['budget']!r}, data "
                                 f"{saved['data']!r} and pretraining {saved['pretrain'] or 'its own'!r}; "
                                 f"this start asks for {budget.name!r}, {record['data']!r} and "
                                 f"{record['pretrain'] or 'its own'!r}: use another --out")
        else:
            fresh_run_dir(self.out, explicit=True)
            with open(meta, "w") as f:
                json.dump(record, f)
        self.data = os.path.abspath(data) if data else self._generate(workers)
        from mindjax.data import load_dataset

        self.ds = load_dataset(self.data)

    def say(self, *a):
        if not self.quiet:
            print(f"[{time.monotonic() - self.t0:7.1f}s]", *a, flush=True)

    def _generate(self, workers):
        from mindjax.data import preset
        from mindjax.data.generate import generate

        path = os.path.join(self.out, "data")
        if not os.path.isfile(os.path.join(path, "manifest.json")):
            self.say(f"generating the {self.budget.preset} dataset")
            generate(path, preset(self.budget.preset), seed=0, workers=workers, progress=not self.quiet)
        return path

    def config(self, variant: str, extra: Optional[dict] = None):
        from mindjax.train.config import load_config

        return load_config(variant, size=self.budget.size, overrides={**self.budget.overrides, **(extra or {})})

    def run(self, name: str) -> str:
        """The run folder of `name`: OUT/name, or the --pretrain run for "pretrain"."""
        if name == "pretrain" and self.pretrain_from:
            return self.pretrain_from
        return os.path.join(self.out, name)

    def train(self, name: str, variant: str, stages: Sequence[str], seed: int = 0, extra: Optional[dict] = None,
              init_from: Optional[str] = "pretrain") -> str:
        """Train `stages` in run `name` (resumed if started before); returns its path."""
        from mindjax.train.loop import run_stage

        cfg = self.config(variant, extra)
        path = self.run(name)
        src = self.run(init_from) if init_from else None
        for st in stages:
            self.say(f"{name}: {st}")
            run_stage(st, self.ds, path, cfg, seed=seed, steps=self.budget.steps.get(st), quiet=self.quiet, init_from=src)
        return path

    def pretrain(self) -> str:
        if self.pretrain_from:
            return self.pretrain_from
        return self.train("pretrain", "mind", PRETRAIN_STAGES, seed=0, init_from=None)

    def evaluate(self, name: str, nav_stage: Optional[str] = None, driver: str = "agent", seed: int = 0,
                 spawn_heading: str = "expert", zero_imagination: bool = False) -> dict:
        """{"aggregate", "episodes"} of a run's navigator on the test split (cached in the run's
        eval/ folder): the aggregates of `mindjax.eval.metrics.aggregate` and the per-episode values
        the intervals need (`compact_episodes`). `seed` draws the evaluation's randomness (the random
        navigator, the random spawn headings), one per navigator seed. `zero_imagination`: a MIND
        run's navigator with its imagination zeroed (`Agent.zero_imagination`)."""
        from mindjax.data.loader import Loader
        from mindjax.eval.evaluate import evaluate, evaluated_questions, load_agent, write_eval
        from mindjax.eval.metrics import DEFAULT_SUCCESS_RADIUS

        tag = (f"{nav_stage or 'last'}-{driver}" + ("-zero-imagination" if zero_imagination else "")
               + ("" if spawn_heading == "expert" else f"-{spawn_heading}-heading"))
        written = os.path.join(self.out, name)  # never into a --pretrain run: it is read only
        os.makedirs(written, exist_ok=True)
        cache = os.path.join(written, f"eval-{tag}.json")
        b = self.budget
        # what the cached result is of: reused only for the same questions, actions, seed and protocol
        key = {"questions": [int(q) for q in evaluated_questions(Loader(self.ds, "test", 1).indices, b.eval_limit)],
               "max_actions": b.eval_max_actions, "seed": seed, "spawn_heading": spawn_heading,
               "success_radius": DEFAULT_SUCCESS_RADIUS}
        if os.path.isfile(cache):
            with open(cache) as f:
                old = json.load(f)
            if all(old.get(k) == v for k, v in key.items()) and "episodes" in old:
                return {"aggregate": old["aggregate"], "episodes": old["episodes"]}
        agent, params, info = load_agent(self.run(name), nav_stage, need_navigator=driver == "agent",
                                         zero_imagination=zero_imagination)
        res = evaluate(agent, params, self.ds, "test", max_actions=b.eval_max_actions, batch_size=b.eval_batch,
                       driver=driver, limit=b.eval_limit, seed=seed, spawn_heading=spawn_heading,
                       success_radius=DEFAULT_SUCCESS_RADIUS)
        res.update(run=self.run(name), nav_stage=info["nav_stage"], variant=info["variant"],
                   zero_imagination=zero_imagination)
        write_eval(written, res)
        got = {"aggregate": res["aggregate"], "episodes": compact_episodes(res)}
        with open(cache + ".tmp", "w") as f:
            json.dump({**key, **got}, f)
        os.replace(cache + ".tmp", cache)
        return got

    def about(self) -> dict:
        """What a results file records of its setting: the dataset and the evaluation protocol."""
        from mindjax.eval.metrics import DEFAULT_SUCCESS_RADIUS

        return {"dataset": {"preset": self.ds.config.preset, "seed": self.ds.manifest.get("seed"),
                            "test_questions": len(self.ds["test"])},
                "seeds": list(self.budget.seeds), "eval_max_actions": self.budget.eval_max_actions,
                "eval_limit": self.budget.eval_limit, "success_radius": DEFAULT_SUCCESS_RADIUS}

    def write(self, name: str, obj: Any) -> str:
        p = os.path.join(self.out, name)
        with open(p + ".tmp", "w") as f:
            json.dump(obj, f, indent=1, sort_keys=True, allow_nan=False, default=_json_default)
        os.replace(p + ".tmp", p)
        return p

    def wall(self) -> float:
        return time.monotonic() - self.t0


def _check_pretrain_run(path: str) -> None:
    """--pretrain: a run folder where every pretraining stage has finished, in it or in the runs it
    took models from (`mindjax train --from`), as the stages that read it look them up."""
    from mindjax.train.restore import run_roots
    from mindjax.train.runs import RunDir

    if not os.path.isfile(os.path.join(path, "summary.json")):
        raise ValueError(f"--pretrain {path!r}: not a run folder with finished stages (no summary.json)")
    done = {s for p in run_roots([path]) if os.path.isfile(os.path.join(p, "summary.json"))
            for s in RunDir(p, {}, True).read_summary()}
    missing = [s for s in PRETRAIN_STAGES if s not in done]
    if missing:
        raise ValueError(f"--pretrain {path!r}: the stage(s) {missing} have not finished there "
                         f"(`mindjax train {missing[0]} --data DIR --run {path}`)")


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    raise TypeError(type(x).__name__)


# ----------------------------------------------------------------------------- numbers

def compact_episodes(result: dict) -> dict:
    """The per-episode values of an `evaluate` result as lists ({"question", "level", "valid",
    metric...}, metrics rounded to 4 decimals): what an experiment's results file keeps."""
    from mindjax.eval.intervals import episode_arrays

    arr = episode_arrays(result)
    out = {"question": arr["question"].tolist(), "level": arr["level"].tolist(), "valid": arr["valid"].tolist()}
    for k, v in arr.items():
        if k not in out:
            out[k] = [round(float(x), 4) for x in v]
    return out


def episode_file(groups: dict) -> dict:
    """The per-episode values of every record of groups {field: {row: [records]}} in one compact
    object: the episodes' questions, levels and validity once ("index"), then per field, row and
    seed the metrics' lists. Refused (PairingError) unless every record holds the same episodes."""
    from mindjax.eval.intervals import check_paired

    runs = {f"{field}/{row}": [r["episodes"] for r in recs] for field, rows in groups.items()
            for row, recs in rows.items()}
    check_paired(runs)
    first = next(iter(runs.values()))[0]
    index = {k: first[k] for k in ("question", "level", "valid")}
    return {"index": index, **{field: {row: [{k: v for k, v in r["episodes"].items() if k not in index} for r in recs]
                                       for row, recs in rows.items()} for field, rows in groups.items()}}


def records_from_file(episodes: dict, field: str) -> dict:
    """{row: [records]} of one field of an `episode_file` object, each record {"episodes": ...}
    with the index put back (what `compare` and `summarise` read)."""
    return {row: [{"episodes": {**episodes["index"], **r}} for r in recs] for row, recs in episodes[field].items()}


def episodes_of(records: Sequence[dict]) -> list:
    """The per-episode values of a row's records (one per seed)."""
    return [r["episodes"] for r in records]


def summarise(rows: dict, metrics: Sequence[str], levels: Sequence[str] = (*LEVELS, "all")) -> dict:
    """{row: {level: {metric: {"mean", "interval", "n_seeds", "n"}}}} of rows {name: [records]}:
    each row's mean with its 95% interval over questions and seeds (`mindjax.eval.intervals`)."""
    from mindjax.eval.intervals import bootstrap_mean

    return {name: {lv: {m: bootstrap_mean(episodes_of(recs), m, lv) for m in metrics} for lv in levels}
            for name, recs in rows.items()}


def compare(claim: str, a_name: str, a_records: Sequence[dict], b_name: str, b_records: Sequence[dict],
            metric: str, level: str = "all", higher_is_better: bool = True) -> dict:
    """One claim 'a beats b' on `metric` at `level`: the paired difference mean(a) - mean(b), its
    95% interval over questions and seeds, and the verdict it gives (`mindjax.eval.intervals`)."""
    from mindjax.eval.intervals import paired_difference

    d = paired_difference(episodes_of(a_records), episodes_of(b_records), metric, level, higher_is_better,
                          names=(a_name, b_name))
    return {"claim": claim, "a_name": a_name, "b_name": b_name, **d}


def claims_markdown(claims: Sequence[dict]) -> list[str]:
    """One line per claim: its verdict, the two means and the paired difference with its interval."""
    from mindjax.eval.intervals import fmt_interval

    out = []
    for c in claims:
        a, b = c["a"]["mean"], c["b"]["mean"]
        nums = (f"{c['a_name']} {'–' if a is None else f'{a:.3f}'} vs {c['b_name']} {'–' if b is None else f'{b:.3f}'}; "
                f"difference {fmt_interval(c['difference'], c['interval'])}")
        out.append(f"- **{c['verdict']}** — {c['claim']}: {nums}")
    return out


def in_order(names, order: Sequence[str]) -> list:
    """`names` in the experiment's row order (a results file's keys come back sorted), any others after."""
    return [n for n in order if n in names] + [n for n in names if n not in order]


def table_markdown(summary: dict, metrics: Sequence[str], levels: Sequence[str] = LEVELS,
                   order: Sequence[str] = ()) -> list[str]:
    """summary (`summarise`'s) -> a Markdown table: one row per method (in `order` first), mean
    [95% interval] per metric and level."""
    from mindjax.eval.intervals import fmt_interval

    head = "| method | " + " | ".join(f"{m} {lv}" for m in metrics for lv in levels) + " |"
    out = [head, "|---|" + "---|" * (len(metrics) * len(levels))]
    for name in in_order(summary, order):
        per = summary[name]
        cells = [fmt_interval(per[lv][m]["mean"], per[lv][m]["interval"], 2) for m in metrics for lv in levels]
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    return out


def write_report(exp: Experiment, title: str, lines: Sequence[str]) -> str:
    p = os.path.join(exp.out, "report.md")
    head = [f"# {title}", "", f"Budget `{exp.budget.name}` (seeds {list(exp.budget.seeds)}, models "
            f"`{exp.budget.size}`, dataset `{exp.ds.config.preset}` at {exp.data}); test split, at most "
            f"{exp.budget.eval_max_actions} actions per episode"
            + (f", {exp.budget.eval_limit} questions evenly spaced over it" if exp.budget.eval_limit else "")
            + f". Wall time {exp.wall():.0f} s.", ""]
    with open(p + ".tmp", "w") as f:
        f.write("\n".join(head + list(lines)) + "\n")
    os.replace(p + ".tmp", p)
    return p


def cli(description: str, argv=None):
    import argparse

    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--budget", default="cpu", choices=list(BUDGETS),
                    help="smoke (tests, minutes) | cpu (default, under 2 hours on 2 cores, its dataset included) | "
                         "full (the paper's scale)")
    ap.add_argument("--out", default=None, help="experiment folder (default: a fresh runs/<experiment>-<budget>[-N])")
    ap.add_argument("--data", default=None, help="use this dataset instead of generating the budget's preset")
    ap.add_argument("--pretrain", default=None, metavar="RUN",
                    help="use RUN's finished perception, vae, imagery and qa (e.g. another experiment's "
                         "OUT/pretrain) instead of pretraining; RUN is only read")
    ap.add_argument("--seeds", type=int, nargs="+", default=None, metavar="SEED",
                    help="navigator seeds (default: the budget's; a verdict between close rows needs more, e.g. 0 1 2 3 4)")
    ap.add_argument("--limit", type=int, default=None, metavar="N",
                    help="evaluate N test questions evenly spaced over the split (default: the budget's)")
    ap.add_argument("--workers", type=int, default=2, help="processes for dataset generation")
    ap.add_argument("--quiet", action="store_true")
    return ap.parse_args(argv)


def main(name: str, run, description: str, argv=None) -> dict:
    """The command line of an experiment: parse, pick the folder (a fresh runs/<name>-<budget>[-N]
    by default), run, print where the report is and the verdicts."""
    from mindjax.train.runs import fresh_run_dir

    args = cli(description, argv)
    out = args.out or fresh_run_dir(os.path.join("runs", f"{name}-{args.budget}"), explicit=False)
    res = run(out, args.budget, args.data, args.quiet, args.workers, pretrain=args.pretrain, seeds=args.seeds,
              limit=args.limit)
    out = os.path.abspath(out)
    print(json.dumps({"out": out, "report": os.path.join(out, "report.md"),
                      "claims": [[c["claim"], c["verdict"]] for c in res["claims"]]}, indent=1))
    return res
