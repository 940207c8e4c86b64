"""`mindjax quickstart`: the whole pipeline on the tiny preset in minutes on a laptop CPU.

    OUT/data/            the tiny dataset (30 houses)
    OUT/mind/            run: perception, vae, imagery, qa, bc, a2c (the MIND agent)
    OUT/pacman/          run: bc, reinforce (PACMAN, BC+REINFORCE), reusing mind/'s pretrained models
    OUT/report.md        metrics table, learning curves, mental images beside the real frames
    OUT/*.png, *.gif     the pictures the report shows

The budgets (`BUDGET`) are small: this shows every part working end to end, not trained agents.
Beside its smoke runs the report evaluates and draws the shipped trained agents
(`mindjax.pretrained`: mind-small, pacman-small) on the same test houses, none of which they
trained on, so that what a trained MIND imagines is seen too.
"""

from __future__ import annotations

import json
import os
import time

from mindjax.train.registry import PRETRAIN_STAGES, stage_steps
from mindjax.train.runs import fresh_run_dir

# updates per stage (of those it runs, `_plan`) and the stage settings of the quickstart
BUDGET = stage_steps({"perception": 400, "vae": 150, "imagery": 100, "qa": 2000, "bc": 300, "a2c": 30, "reinforce": 30})
# small models and, for so few updates, larger learning rates than the paper's (VAE 1e-4, imagery
# 1e-5, which `mindjax train` keeps as defaults)
OVERRIDES = {
    "agent.size": "small", "vae.lr": 1e-3, "imagery.lr": 1e-3,
    "perception.batch_size": 16, "vae.batch_size": 16, "imagery.batch_size": 8, "imagery.window": 16,
    "qa.batch_size": 16, "bc.batch_size": 8, "bc.window": 20, "bc.check_every": 10, "bc.master_accuracy": 0.75, "bc.level_patience": 4,
    "a2c.batch_size": 8, "a2c.max_actions": 30, "a2c.spawn_levels": ["T-10"],
    "reinforce.batch_size": 8, "reinforce.max_actions": 30, "reinforce.spawn_levels": ["T-10"],
    **{f"{s}.log_every": 5 for s in BUDGET}, **{f"{s}.checkpoint_every": 40 for s in BUDGET}, "qa.checkpoint_every": 500,
}
# mindjax eval's own cap: the expert needs up to about 60 actions from the T-50 spawns, more than
# any smaller cap leaves it
EVAL_MAX_ACTIONS = 100
ORACLE = "oracle navigation (expert + MIND's QA)"
SHIPPED = ("mind-small", "pacman-small")


def _plan():
    mind = [(s, BUDGET[s]) for s in PRETRAIN_STAGES + ("bc", "a2c")]
    pacman = [("bc", BUDGET["bc"]), ("reinforce", BUDGET["reinforce"])]
    return mind, pacman


def quickstart(out: str | None = None, explicit: bool = False, quiet: bool = False) -> dict:
    from mindjax.data import load_dataset, preset
    from mindjax.data.generate import generate
    from mindjax.eval.evaluate import evaluate, load_agent, write_eval
    from mindjax.pretrained import load_pretrained
    from mindjax.train.config import load_config
    from mindjax.train.loop import run_stage

    out = fresh_run_dir(out or os.path.join("runs", "quickstart"), explicit)
    t0 = time.monotonic()
    timings = {}
    say = (lambda *a: None) if quiet else (lambda *a: print(*a, flush=True))  # noqa: E731

    say(f"[quickstart] {out}: generating the tiny dataset")
    t = time.monotonic()
    generate(os.path.join(out, "data"), preset("tiny"), seed=0, workers=max(1, min(2, os.cpu_count() or 1)),
             progress=not quiet)
    ds = load_dataset(os.path.join(out, "data"))
    timings["data"] = time.monotonic() - t

    mind_plan, pacman_plan = _plan()
    runs = {"mind": os.path.join(out, "mind"), "pacman": os.path.join(out, "pacman")}
    for variant, plan in (("mind", mind_plan), ("pacman", pacman_plan)):
        cfg = load_config(variant, overrides=OVERRIDES)
        for stage, steps in plan:
            say(f"[quickstart] {variant}: stage {stage} ({steps} updates)")
            t = time.monotonic()
            run_stage(stage, ds, runs[variant], cfg, seed=0, steps=steps, quiet=quiet,
                      init_from=runs["mind"] if variant == "pacman" else None)
            timings[f"{variant}/{stage}"] = time.monotonic() - t

    results = {}
    # the two agents navigating themselves, then MIND's answerer behind the expert (the ceiling)
    for name, run, driver in (("mind", runs["mind"], "agent"), ("pacman", runs["pacman"], "agent"),
                              (ORACLE, runs["mind"], "expert")):
        say(f"[quickstart] evaluating {name} on test")
        t = time.monotonic()
        agent, params, info = load_agent(run)
        res = evaluate(agent, params, ds, "test", max_actions=EVAL_MAX_ACTIONS, batch_size=16, progress=not quiet,
                       driver=driver)
        res.update(run=os.path.abspath(run), nav_stage=info["nav_stage"], variant=info["variant"])
        write_eval(run, res)
        results[name] = res
        timings[f"eval/{name}"] = time.monotonic() - t
    shipped = {name: load_pretrained(name) for name in SHIPPED}
    for name, (agent, params, info) in shipped.items():  # the trained agents, on the same houses
        say(f"[quickstart] evaluating the shipped {name} on test")
        t = time.monotonic()
        res = evaluate(agent, params, ds, "test", max_actions=EVAL_MAX_ACTIONS, batch_size=16, progress=not quiet)
        res.update(run=None, pretrained=name, nav_stage=info["nav_stage"], variant=info["variant"])
        write_eval(os.path.join(out, name), res)
        results[f"{name} (shipped)"] = res
        timings[f"eval/{name}"] = time.monotonic() - t

    say("[quickstart] writing the report")
    t = time.monotonic()
    pictures = _pictures(out, ds, runs, shipped["mind-small"])
    timings["report"] = time.monotonic() - t
    timings["total"] = time.monotonic() - t0
    _write_report(out, results, pictures, timings)
    return {"out": out, "report": os.path.join(out, "report.md"), "wall_s": round(timings["total"], 1),
            "all": {v: r["aggregate"]["all"] for v, r in results.items()}}


def _pictures(out, ds, runs, trained) -> dict:
    """Learning curves, and for the first test question: MIND's mental images beside the real
    frames, its GIF with the imagined subgoal inset, and the top-down paths of MIND and PACMAN;
    then the same of the shipped MIND agent `trained` (load_pretrained's triple) in OUT/mind-small/."""
    from mindjax.data.loader import Loader
    from mindjax.eval.pictures import episode_pictures
    from mindjax.train.runs import RunDir
    from mindjax.viz import plot_learning_curves

    pics = {}
    for variant, run in runs.items():
        records = RunDir(run, {}, True).read_metrics()
        p = os.path.join(out, f"curves_{variant}.png")
        plot_learning_curves(p, records, metrics=("loss",), title=f"{variant}: loss per stage", smooth=3,
                             per_stage=True)
        pics[f"curves_{variant}"] = p
    q = int(Loader(ds, "test", 1).indices[0])
    ep = episode_pictures(runs["mind"], q, out, data=ds.path, split="test", level=0,
                          others={"PACMAN (reinforce)": runs["pacman"]}, max_actions=EVAL_MAX_ACTIONS)
    pics.update(mental_grid=ep["files"]["mental_images"], mental_gif=ep["files"]["gif"], topdown=ep["files"]["topdown"],
                question=f"{ep['question']} (answer: {ep['answer']})", ahead=ep["ahead"])
    tr = episode_pictures(trained, q, os.path.join(out, "mind-small"), data=ds.path, split="test", level=0,
                          max_actions=EVAL_MAX_ACTIONS)
    pics.update(trained_grid=tr["files"]["mental_images"], trained_gif=tr["files"]["gif"], trained_ahead=tr["ahead"])
    return pics


def _future(ahead):
    return "at the next planner step" if ahead is None else f"{ahead} actions on"


def _fmt(v):
    return "–" if v is None else f"{v:.3f}"


def _write_report(out, results, pics, timings):
    from mindjax.eval.metrics import by_type_markdown

    cols = ("d_0", "d_T", "d_delta", "d_min", "success", "spl", "stop", "episode_length", "accuracy", "reciprocal_rank")
    rows = ["| agent | level | n | d_0 | d_T | d_delta | d_min | success | SPL | stop | episode length | accuracy | MRR |",
            "|---" * (len(cols) + 3) + "|"]
    for variant, res in results.items():
        for lv, a in res["aggregate"].items():
            who = variant if res["driver"] == "expert" else f"{variant} ({res['nav_stage']})"
            rows.append(f"| {who} | {lv} | {a['n']} | " + " | ".join(
                _fmt(a[k]) for k in cols) + " |")
    rel = lambda p: os.path.relpath(p, out)  # noqa: E731
    text = [
        "# mindjax quickstart", "",
        "The tiny preset (30 houses), every training stage at a small budget, and evaluation on the test",
        f"split from the T-10/30/50 spawns with at most {EVAL_MAX_ACTIONS} actions. These budgets show the",
        "pipeline working end to end; they do not train agents to the paper's level.", "",
        "**Rows `mind`, `pacman` and the oracle are this quickstart's smoke runs (minutes of training); rows "
        "marked `(shipped)` are the trained agents that ship with mindjax (`mindjax pretrained`), on the same "
        "test houses, none of which they trained on.**", "",
        "## Metrics (test split)", "", *rows, "",
        "## Answering behind the expert (test split, per question type)", "",
        "The expert walks each episode; MIND's answerer answers from the last five frames. Chance is 1/k for",
        "the k answers of a type (as `mindjax data stats` reports it).", "",
        by_type_markdown(results[ORACLE]["by_type"]), "",
        "## Learning curves", "", f"![mind]({rel(pics['curves_mind'])})", f"![pacman]({rel(pics['curves_pacman'])})", "",
        "## What MIND imagines", "", f"Question: {pics['question']}", "",
        "Top: the frames the agent saw at its planner steps; middle: the decoded mental image of the code",
        f"the imagery model predicts {_future(pics['ahead'])}, after the action chosen there; bottom: the frame",
        "the agent really saw there (white: the episode had ended first). An imagination that",
        "predicts looks like the bottom row, not like the top one.", "",
        f"![mental images]({rel(pics['mental_grid'])})", "", f"![episode]({rel(pics['mental_gif'])})", "",
        "## What a trained MIND imagines (the shipped mind-small)", "",
        f"The same question and spawn; its imagery predicts {_future(pics['trained_ahead'])}.", "",
        f"![trained mental images]({rel(pics['trained_grid'])})", "", f"![trained episode]({rel(pics['trained_gif'])})", "",
        "## Paths", "", f"![top-down]({rel(pics['topdown'])})", "",
        "## Time (s)", "", "| part | s |", "|---|---|", *[f"| {k} | {v:.1f} |" for k, v in timings.items()], "",
    ]
    with open(os.path.join(out, "report.md"), "w") as f:
        f.write("\n".join(text))
    with open(os.path.join(out, "timings.json"), "w") as f:
        json.dump({k: round(v, 2) for k, v in timings.items()}, f, indent=1, sort_keys=True)
