"""The `mindjax` command.

    mindjax demo [--out DIR] [--seed S] [--steps N]
        generate a house, walk the minimum-action expert from a start to an object,
        and write pictures: a top-down map with the path, a strip and a GIF of
        the egocentric frames, and summary.json.

    mindjax data generate --preset tiny --out DIR [--seed S] [--workers N] [--overwrite]
        generate the EQA dataset (questions, expert paths, spawns) into DIR;
        deterministic, parallel over houses, resumable (run it again after a kill).

    mindjax data stats DIR [--json]
        counts, answer entropy, blindfold accuracy, expert path lengths, drops.

    mindjax train STAGE --data DIR --run RUN_DIR [--steps N] [--seed S] [--config FILE.json]
                  [--set KEY=VALUE ...] [--variant pacman|mind|blindfold] [--size paper|small]
                  [--from RUN_DIR] [--log jsonl,tensorboard,wandb] [--quiet]
        one training stage (perception, vae, imagery, qa, bc, dagger, a2c, reinforce) into a run folder;
        the same command again resumes it from its last checkpoint.

    mindjax eval --run RUN_DIR [--split test] [--stage a2c|reinforce|dagger|bc] [--driver agent|expert|random|forward|map|map-truth]
                 [--spawn-heading expert|random] [--success-radius R]
        EQA, success and SPL metrics at T-10/30/50 as JSON and a Markdown table, in RUN_DIR/eval/.

    mindjax compare --a EVAL.json [...] --b EVAL.json [...] [--metric success] [--level all]
        the paired difference of two evaluations (files: one per seed), its 95% interval and verdict.

    mindjax viz episode --run RUN_DIR --question ID [--split test] [--level T-10] [--compare RUN_DIR]
                        [--driver agent|map|map-truth]
        mental images between the real frames and the real frames k actions later that they imagine,
        a GIF with the imagined subgoal inset, top-down paths.

    mindjax eval --pretrained mind-small | pacman-small [--data DIR] [--out DIR]
    mindjax viz episode --pretrained NAME --question ID
    mindjax pretrained [--json]
        the shipped trained agents: evaluated or drawn on the tiny preset (shipped too) or --data;
        their held-out figures.

    mindjax quickstart [--out DIR]
        the whole pipeline on the tiny preset: data, every stage, evaluation and a report.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from mindjax import __version__
from mindjax.actions import STOP
from mindjax.compile_cache import enable_compilation_cache
from mindjax.data.config import PRESETS, SPLITS


def _pick_episode(house, rng):
    """A start pose, a target next to an object in another room (or the farthest free cell), the
    heading that faces the object from there (None for the far cell) and what it is."""
    import numpy as np

    centers = house.free_points()
    start = centers[rng.integers(len(centers))]
    start_room = house.room_at(*start)
    objs = [o for o in house.objects if o.room != start_room] or list(house.objects)
    if objs:
        o = objs[rng.integers(len(objs))]
        oc = np.array([(o.aabb[0] + o.aabb[3]) / 2, (o.aabb[1] + o.aabb[4]) / 2])
        target = centers[np.argmin(np.linalg.norm(centers - oc, axis=1))]
        face = float(np.arctan2(oc[1] - target[1], oc[0] - target[0]))
        what = f"the {o.color} {o.kind.replace('_', ' ')} in the {house.rooms[o.room].type.replace('_', ' ')}"
    else:
        target = centers[np.argmax(np.linalg.norm(centers - start, axis=1))]
        face, what = None, "the far end of the house"
    # a start heading on the 9-degree lattice of absolute headings, so that the expert's reachable
    # headings include the one nearest to facing the object (within half a turn)
    from mindjax.sim.physics import PhysicsConfig

    turn = np.deg2rad(PhysicsConfig().turn_deg)
    yaw = float(np.round(rng.uniform(-np.pi, np.pi) / turn) * turn)
    return np.array([start[0], start[1], yaw], np.float32), target.astype(np.float32), face, what


def cmd_demo(args) -> int:
    import jax
    import numpy as np
    from tqdm import tqdm

    from mindjax.train.runs import fresh_run_dir
    from mindjax.scenes import generate_house
    from mindjax.sim import CameraConfig, EnvConfig, Episode, EQAEnv
    from mindjax.sim.rollout import expert_plan, expert_policy, rollout
    from mindjax.viz import plot_topdown, save_frame_strip, save_gif

    made = args.out is not None and not os.path.exists(args.out)
    if args.out is not None:  # a busy --out is refused before anything runs
        fresh_run_dir(args.out, explicit=True)
    t0 = time.time()
    steps = ["generate house", "compile + roll out", "write pictures"]
    bar = tqdm(total=len(steps), desc="demo", disable=args.quiet, unit="stage")
    bar.set_postfix_str(steps[0])
    house = generate_house(args.seed)
    rng = np.random.default_rng(args.seed)
    start, target, face, what = _pick_episode(house, rng)
    env = EQAEnv(EnvConfig(camera=CameraConfig(width=args.resolution, height=args.resolution), max_actions=args.steps))
    scene = house.to_arrays(env.config.physics.max_boxes)
    bar.update()
    bar.set_postfix_str(steps[1])

    @jax.jit  # the house is an argument, not a constant: one compile serves every house
    def run(key, scene, episode):
        state = env.reset(key, scene, episode)
        plan = expert_plan(env, state, target_yaw=face)  # ending turned towards the object
        return plan.found, rollout(env, expert_policy(plan), state, key, args.steps)

    found, (final, traj) = run(jax.random.key(args.seed), scene, Episode(start, target))
    if not bool(found):
        bar.close()
        if made:
            os.rmdir(args.out)  # made (empty) above to refuse a busy folder early: nothing is left behind
        raise ValueError(f"--steps {args.steps}: the expert finds no path to {what} in house {args.seed} within "
                         f"{args.steps} actions; give it more (--steps), or another house (--seed)")
    out = args.out if args.out is not None else fresh_run_dir(os.path.join("runs", "demo"), explicit=False)
    traj = jax.tree_util.tree_map(np.asarray, traj)
    n = int(np.argmax(traj.done)) + 1 if traj.done.any() else args.steps
    poses = np.concatenate([traj.pose[:n], np.asarray(final.pose)[None]])
    frames = np.concatenate([traj.rgb[:n], np.asarray(final.obs.rgb)[None]])
    bar.update()
    bar.set_postfix_str(steps[2])
    plot_topdown(house, os.path.join(out, "topdown.png"), paths={"expert": poses}, target=target,
                 title=f"house {args.seed}: walk to {what}")
    save_frame_strip(os.path.join(out, "frames.png"), frames, columns=10, every=max(1, len(frames) // 40),
                     actions=traj.action[:n])
    save_gif(os.path.join(out, "episode.gif"), frames)
    names = ["forward", "turn_left", "turn_right", "stop"]
    summary = {
        "seed": args.seed, "rooms": [r.type for r in house.rooms], "objects": len(house.objects),
        "boxes": house.n_boxes, "target": what, "actions": int(n),
        "action_counts": {k: int((traj.action[:n] == i).sum()) for i, k in enumerate(names)},
        "d_0": float(np.asarray(traj.dist_to_target[0]) + np.asarray(traj.reward[0])) if n else None,
        "d_T": float(traj.dist_to_target[n - 1]), "stopped": bool(traj.done[:n].any() and traj.action[n - 1] == STOP),
        "facing_error_deg": None if face is None else float(np.degrees(np.abs(np.angle(np.exp(1j * (
            float(np.asarray(final.pose)[2]) - face)))))),
        "resolution": f"{args.resolution}x{args.resolution}", "wall_s": round(time.time() - t0, 2),
        "files": ["topdown.png", "frames.png", "episode.gif"],
    }
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    bar.update()
    bar.close()
    print(json.dumps({"out": out, **{k: summary[k] for k in ("target", "actions", "d_0", "d_T", "stopped", "wall_s")}}))
    return 0


def cmd_data_generate(args) -> int:
    from mindjax.data import preset
    from mindjax.data.generate import generate

    cfg = preset(args.preset, **({"balance": False} if args.no_balance else {}))
    t0 = time.time()
    m = generate(args.out, cfg, seed=args.seed, workers=args.workers, overwrite=args.overwrite,
                 progress=not args.quiet)
    print(json.dumps({"out": args.out, "preset": args.preset, "seed": args.seed,
                      "questions": m["counts"]["questions"], "houses": m["counts"]["houses"],
                      "wall_s": round(time.time() - t0, 2)}))
    return 0


def cmd_data_stats(args) -> int:
    from mindjax.data.stats import dataset_stats, format_stats

    st = dataset_stats(args.dir)
    print(json.dumps(st, sort_keys=True) if args.json else format_stats(st))
    return 0


def _train_config(args):
    from mindjax.train.agent import AgentConfig
    from mindjax.train.checkpoint import config_from_dict
    from mindjax.train.config import flatten_overrides, load_config, parse_set, read_config_file

    overrides = {**flatten_overrides(read_config_file(args.config) if args.config else {}), **parse_set(args.set_)}
    cfg = load_config(args.variant or "mind", args.size or "paper", overrides)
    run_cfg = os.path.join(args.run, "config.json")
    explicit = args.variant or args.size or any(str(k).startswith("agent") for k in overrides)
    if not explicit and os.path.isfile(run_cfg):
        import dataclasses

        with open(run_cfg) as f:  # an existing run keeps its agent unless the command names one
            cfg = dataclasses.replace(cfg, agent=config_from_dict(AgentConfig, json.load(f)["agent"]))
    return cfg


def cmd_train(args) -> int:
    from mindjax.train.loop import run_stage
    from mindjax.train.parallel import initialize_distributed

    initialize_distributed()
    cfg = _train_config(args)
    entry = run_stage(args.stage, args.data, args.run, cfg, seed=args.seed, steps=args.steps, quiet=args.quiet,
                      init_from=args.init_from, cache_dir=args.cache_dir, log=args.log,
                      from_other_dataset=args.from_other_dataset)
    print(json.dumps({"stage": args.stage, "run": os.path.abspath(args.run), **{k: entry[k] for k in (
        "final_step", "final_losses", "wall_time_s", "params_sha256")}}, sort_keys=True))
    return 0


def _source(args, need_navigator: bool = True, models=None):
    """(agent, params, info, out folder, dataset folder) of `--run` or `--pretrained`: a shipped
    agent is evaluated on --data, else on the tiny preset (mindjax.pretrained.tiny_dataset),
    its files written to --out (default runs/pretrained-<name>)."""
    from mindjax.eval.evaluate import load_agent

    if args.pretrained:
        from mindjax.pretrained import load_pretrained, tiny_dataset

        if args.stage:
            raise ValueError("--stage: a pretrained agent has one navigator; --stage is for --run")
        agent, params, info = load_pretrained(args.pretrained, zero_imagination=getattr(args, "zero_imagination", False))
        data = args.data or tiny_dataset(progress=not getattr(args, "quiet", False))
        out = args.out or os.path.join("runs", f"pretrained-{args.pretrained}")
        os.makedirs(out, exist_ok=True)  # one folder per shipped agent: eval files are never overwritten
        return agent, params, info, out, data
    if models is not None:
        agent, params, info = load_agent(args.run, models=models)
    else:
        agent, params, info = load_agent(args.run, args.stage, need_navigator=need_navigator,
                                         zero_imagination=args.zero_imagination)
    data = args.data or info["data"]
    if not data:
        raise ValueError(f"{args.run!r} does not record its dataset; pass --data DIR")
    return agent, params, info, args.out or args.run, data


def cmd_eval(args) -> int:
    from mindjax.data import load_dataset
    from mindjax.eval.evaluate import evaluate, write_eval
    from mindjax.eval.metrics import check_success_radius

    try:  # refused before anything is loaded or written
        check_success_radius(args.success_radius)
    except ValueError as e:
        raise ValueError(f"--success-radius: {e}") from None
    if args.zero_imagination and (args.imagery or args.driver != "agent"):
        raise ValueError("--zero-imagination: the agent's own navigation only (--driver agent, without --imagery): "
                         "no other driver or evaluation reads the planner's imagination")
    agent, params, info, out, data = _source(args, need_navigator=args.driver == "agent",
                                             models=("vae", "imagery") if args.imagery and not args.pretrained else None)
    if args.imagery:  # the world model alone: no navigator or answerer needed
        return _eval_imagery(args, agent, params, data, out, info)
    result = evaluate(agent, params, load_dataset(data), split=args.split, max_actions=args.max_actions,
                      batch_size=args.batch_size, seed=args.seed, driver=args.driver, progress=not args.quiet,
                      limit=args.limit, success_radius=args.success_radius, spawn_heading=args.spawn_heading)
    result.update(run=os.path.abspath(args.run) if args.run else None, nav_stage=info["nav_stage"],
                  variant=info["variant"], untrained=info["untrained"], zero_imagination=agent.zero_imagination,
                  **({"pretrained": args.pretrained, "data": os.path.abspath(data)} if args.pretrained else {}))
    paths = write_eval(out, result)
    print(json.dumps({"json": paths[0], "markdown": paths[1], "all": result["aggregate"]["all"],
                      "by_type": result["by_type"]["all"]}, sort_keys=True))
    return 0


def cmd_compare(args) -> int:
    """The paired difference of two evaluations (each one or more eval JSON files, one per seed)."""
    from mindjax.eval.intervals import episode_arrays, paired_difference

    def read(paths):
        runs = []
        for p in paths:
            try:
                with open(p) as f:
                    runs.append(episode_arrays(json.load(f)))
            except (OSError, json.JSONDecodeError, KeyError) as e:
                raise ValueError(f"{p!r} is not an evaluation file of `mindjax eval` ({type(e).__name__}: {e})") from None
        return runs

    a, b = read(args.a), read(args.b)
    names = (" + ".join(args.a), " + ".join(args.b))
    out = paired_difference(a, b, args.metric, args.level, higher_is_better=not args.lower_is_better, names=names)
    print(json.dumps({"a": args.a, "b": args.b, **out}, sort_keys=True))
    return 0


def _eval_imagery(args, agent, params, data, out, info) -> int:
    from mindjax.data import load_dataset
    from mindjax.eval.imagery import imagery_metrics, trained_ahead, write_imagery_eval

    if not agent.config.uses_mind:
        raise ValueError(f"--imagery: the world model is MIND's ({info.get('pretrained') or args.run!r} is "
                         f"{agent.config.variant})")
    default = info["ahead"] if "ahead" in info else trained_ahead(args.run)  # the k it trained for
    ahead = default if args.ahead is None else args.ahead
    result = imagery_metrics(agent, params, load_dataset(data), split=args.split, ahead=ahead,
                             questions=args.questions, progress=not args.quiet)
    result.update(run=os.path.abspath(args.run) if args.run else None, variant=agent.config.variant,
                  **({"pretrained": args.pretrained} if args.pretrained else {}))
    paths = write_imagery_eval(out, result)
    keys = ("vae_recon_mse", "mean_frame_mse", "imagery_mse", "copy_mse", "imagery_nll", "copy_nll", "active_units",
            "latent_dim")
    print(json.dumps({"json": paths[0], "markdown": paths[1], **{k: result[k] for k in keys}}, sort_keys=True))
    return 0


def cmd_viz_episode(args) -> int:
    from mindjax.data.spawns import SPAWN_LEVELS
    from mindjax.eval.pictures import episode_pictures

    if args.driver != "agent":
        if args.compare:
            raise ValueError(f"--compare: draws other runs' agents beside this run's agent (--driver agent), "
                             f"not beside the map navigator (--driver {args.driver})")
        if args.pretrained:
            raise ValueError(f"--driver {args.driver}: draws a run's map navigator (--run); a pretrained agent "
                             f"is drawn with --driver agent")
        from mindjax.eval.pictures import map_episode_pictures

        out = args.out or os.path.join(args.run, "pictures")
        res = map_episode_pictures(args.run, args.question, out, args.driver, data=args.data, split=args.split,
                                   level=SPAWN_LEVELS.index(args.level), max_actions=args.max_actions)
        print(json.dumps(res, sort_keys=True))
        return 0
    args.stage = None
    if args.pretrained:
        agent, params, info, out, data = _source(args)
        source, out = (agent, params, info), args.out or os.path.join(out, "pictures")
    else:
        source, out, data = args.run, args.out or os.path.join(args.run, "pictures"), args.data
    others = {os.path.basename(os.path.normpath(r)): r for r in (args.compare or [])}
    res = episode_pictures(source, args.question, out, data=data, split=args.split,
                           level=SPAWN_LEVELS.index(args.level), others=others, max_actions=args.max_actions)
    print(json.dumps(res, sort_keys=True))
    return 0


def cmd_pretrained(args) -> int:
    from mindjax.pretrained import available, figures_markdown, manifest

    if args.json:
        print(json.dumps({n: {k: manifest(n).get(k) for k in ("variant", "nav_stage", "trained_by", "trained_on",
                                                                 "figures")} for n in available()}, sort_keys=True))
    else:
        print(figures_markdown())
    return 0


def cmd_quickstart(args) -> int:
    from mindjax.quickstart import quickstart

    report = quickstart(args.out, explicit=args.out is not None, quiet=args.quiet)
    print(json.dumps(report, sort_keys=True))
    return 0


# exit statuses: distinct for a usage error (argparse's own), a refused run (bad input, named; nothing
# written), a run that failed once started (a non-finite loss: the last checkpoint is the last good
# one; a lost generation worker) and one stopped by Ctrl-C (128 + SIGINT, the shells' convention)
EXIT_OK, EXIT_USAGE, EXIT_REFUSED, EXIT_FAILED, EXIT_INTERRUPTED = 0, 2, 3, 4, 130


class _Help(argparse.RawDescriptionHelpFormatter):
    """Every option with a value by default ends its help with it; descriptions keep their line
    breaks. Flags, required options and those whose help says their default (None) are left as
    they are."""

    def _get_help_string(self, action):
        h = action.help or ""
        d = action.default
        if "%(default)" in h or action.required or not action.option_strings or d is None or d is False \
                or d == [] or d == argparse.SUPPRESS:
            return h
        return f"{h} (default: %(default)s)"


def _parser() -> argparse.ArgumentParser:
    from mindjax.data.spawns import SPAWN_LEVELS
    from mindjax.eval.evaluate import EVAL_BATCH, SPAWN_HEADINGS
    from mindjax.eval.map_driver import MAP_DRIVERS
    from mindjax.eval.metrics import DEFAULT_SUCCESS_RADIUS
    from mindjax.train.agent import SIZES, VARIANTS
    from mindjax.train.episodes import DRIVERS
    from mindjax.train.registry import NAV_STAGES, STAGES
    from mindjax.pretrained import available
    from mindjax.train.tracking import TRACKERS

    parser = argparse.ArgumentParser(prog="mindjax", description=__doc__, formatter_class=_Help,
                                     epilog="exit status: 0 done, 2 usage error, 3 refused (bad input, named; "
                                            "nothing written), 4 failed after starting (e.g. a non-finite loss)")
    parser.add_argument("--version", action="version", version=f"mindjax {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    def command(parent, name, help):
        return parent.add_parser(name, help=help, description=help, formatter_class=_Help)

    p = command(sub, "demo", "walk an expert through a procedural house and write pictures")
    p.add_argument("--out", default=None, help="run folder (default: a fresh runs/demo[-N])")
    p.add_argument("--seed", type=int, default=0, help="the house and the start")
    p.add_argument("--steps", type=int, default=150, help="action budget of the episode")
    p.add_argument("--resolution", type=int, default=96, help="frame side in pixels")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_demo)
    data = command(sub, "data", "the EQA dataset: generate, stats")
    dsub = data.add_subparsers(dest="data_command", required=True)
    g = command(dsub, "generate", "generate (or resume) a dataset")
    g.add_argument("--preset", default="tiny", choices=list(PRESETS), help="dataset size")
    g.add_argument("--out", required=True, help="dataset folder (never overwritten without --overwrite)")
    g.add_argument("--seed", type=int, default=0, help="the houses and questions")
    g.add_argument("--workers", type=int, default=1, help="processes, parallel over houses")
    g.add_argument("--overwrite", action="store_true", help="replace an existing dataset in --out")
    g.add_argument("--no-balance", action="store_true", help="turn answer balancing off")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=cmd_data_generate)
    st = command(dsub, "stats", "statistics of a dataset (verifies every file first)")
    st.add_argument("dir", help="dataset folder")
    st.add_argument("--json", action="store_true", help="one JSON object on stdout")
    st.set_defaults(func=cmd_data_stats)

    tr = command(sub, "train", "run (or resume) one training stage in a run folder")
    tr.add_argument("stage", choices=list(STAGES), help="the stage: " + ", ".join(STAGES))
    tr.add_argument("--data", required=True, help="dataset folder (mindjax data generate)")
    tr.add_argument("--run", required=True, help="run folder: created, or resumed when it holds this run")
    tr.add_argument("--steps", type=int, default=None, help="updates (default: the stage config's)")
    tr.add_argument("--seed", type=int, default=0, help="initialisation and batches")
    tr.add_argument("--config", default=None, help="JSON file of overrides, e.g. {\"bc.lr\": 1e-3, \"agent.size\": \"small\"}")
    tr.add_argument("--set", dest="set_", action="append", default=[], metavar="KEY=VALUE",
                    help="one override over --config, repeatable: --set bc.lr=1e-3 --set agent.size=small "
                         "(the value read as JSON, else as a string)")
    tr.add_argument("--variant", default=None, choices=list(VARIANTS), help="default: the run's, else mind")
    tr.add_argument("--size", default=None, choices=list(SIZES), help="model sizes (default: the run's, else paper)")
    tr.add_argument("--from", dest="init_from", default=None,
                    help="run folder to take finished earlier stages from (trained on the same dataset)")
    tr.add_argument("--from-other-dataset", action="store_true",
                    help="accept a --from run trained on another dataset (its fingerprint differs)")
    tr.add_argument("--log", default="jsonl", metavar="WRITERS",
                    help=f"comma-separated metric writers out of {', '.join(TRACKERS)}; RUN/metrics.jsonl is "
                         "always written (resume reads it); tensorboard writes RUN/tensorboard/, wandb a W&B "
                         "run in RUN/wandb/ (WANDB_MODE=offline to stay local); pip install 'mindjax[track]'")
    tr.add_argument("--quiet", action="store_true", help="no progress bar (metrics still go to metrics.jsonl)")
    tr.add_argument("--cache-dir", default=None,
                    help="keep the frozen-input cache (bc, qa, imagery) in files here; a later stage with the same "
                         "dataset, models and frozen checkpoint reads it (checked) instead of computing it again")
    tr.set_defaults(func=cmd_train)

    ev = command(sub, "eval", "EQA metrics of a trained run at T-10/30/50")
    who = ev.add_mutually_exclusive_group(required=True)
    who.add_argument("--run", help="run folder (mindjax train)")
    who.add_argument("--pretrained", metavar="NAME", help=f"a shipped agent ({', '.join(available()) or 'none'}), "
                     "evaluated on --data, else on the tiny preset's test houses (shipped with it)")
    ev.add_argument("--split", default="test", choices=list(SPLITS), help="questions of this split")
    ev.add_argument("--stage", default=None, choices=list(NAV_STAGES),
                    help=f"navigator (default: the first finished of {', '.join(NAV_STAGES)})")
    ev.add_argument("--driver", default="agent", choices=[*DRIVERS, *MAP_DRIVERS],
                    help="who navigates: the agent, a scripted walker (expert: oracle navigation, "
                         "random, forward) or the map navigator (map: the perception model's segmentation, "
                         "map-truth: the camera's); the run's QA model answers behind each")
    ev.add_argument("--data", default=None, help="dataset folder (default: the one the run trained on)")
    ev.add_argument("--out", default=None, help="folder whose eval/ gets the files (default: the run folder; "
                                                "with --pretrained runs/pretrained-NAME)")
    ev.add_argument("--max-actions", type=int, default=100, help="action budget of an episode")
    ev.add_argument("--batch-size", type=int, default=EVAL_BATCH, help="episodes in lockstep")
    ev.add_argument("--limit", type=int, default=None, help="N of the split's questions, evenly spaced over it (so over its houses)")
    ev.add_argument("--seed", type=int, default=0, help="the evaluation's randomness (random walker, random headings)")
    ev.add_argument("--success-radius", type=float, default=DEFAULT_SUCCESS_RADIUS, metavar="R",
                    help="metres: success is stopping within R of the target")
    ev.add_argument("--spawn-heading", default="expert", choices=list(SPAWN_HEADINGS),
                    help="expert: the paper's (the spawn faces along the expert's way in); random: the same "
                         "positions, a uniform heading from --seed")
    ev.add_argument("--zero-imagination", action="store_true",
                    help="a MIND run's navigator with its imagination zeroed: the planner reads zeros instead of the "
                         "imagery model's hidden state (the control for whether it uses what it imagines)")
    ev.add_argument("--quiet", action="store_true", help="no progress bar")
    ev.add_argument("--imagery", action="store_true",
                    help="the world model instead (mind): VAE reconstruction vs the mean frame, imagery vs copying "
                         "the present, active latent units; RUN/eval/<split>-imagery[-N].{json,md}")
    ev.add_argument("--questions", type=int, default=100, help="with --imagery: N of the split's questions, evenly spaced over its houses (0: all)")
    ev.add_argument("--ahead", type=int, default=None,
                    help="with --imagery: actions ahead the imagery predicts (default: the run's imagery.ahead)")
    ev.set_defaults(func=cmd_eval)

    cp = command(sub, "compare", "paired difference of two evaluations with its 95%% interval and verdict")
    cp.add_argument("--a", nargs="+", required=True, metavar="EVAL_JSON", help="A's eval files (one per seed)")
    cp.add_argument("--b", nargs="+", required=True, metavar="EVAL_JSON", help="B's eval files (one per seed)")
    cp.add_argument("--metric", default="success", help="a per-episode metric")
    cp.add_argument("--level", default="all", choices=[*SPAWN_LEVELS, "all"], help="spawn level, or all of them")
    cp.add_argument("--lower-is-better", action="store_true", help="the claim 'A beats B' means lower (d_T, d_min)")
    cp.set_defaults(func=cmd_compare)

    viz = command(sub, "viz", "pictures of a trained agent")
    vsub = viz.add_subparsers(dest="viz_command", required=True)
    ve = command(vsub, "episode", "mental images, GIF with the imagined subgoal, top-down paths of one question")
    who = ve.add_mutually_exclusive_group(required=True)
    who.add_argument("--run", help="run folder (mindjax train)")
    who.add_argument("--pretrained", metavar="NAME", help=f"a shipped agent ({', '.join(available()) or 'none'}), "
                     "on --data, else on the tiny preset")
    ve.add_argument("--question", type=int, required=True, help="question index within the split")
    ve.add_argument("--split", default="test", choices=list(SPLITS), help="the question's split")
    ve.add_argument("--level", default="T-10", choices=list(SPAWN_LEVELS), help="spawn")
    ve.add_argument("--compare", action="append", help="another run whose path is drawn too (repeatable)")
    ve.add_argument("--driver", default="agent", choices=["agent", *MAP_DRIVERS],
                    help="the run's agent, or the map navigator with the run's perception: its map "
                         "as it is built beside the frames (map_q<Q>.gif, map_q<Q>.png)")
    ve.add_argument("--data", default=None, help="dataset folder (default: the one the run trained on)")
    ve.add_argument("--max-actions", type=int, default=100, help="action budget of the episode")
    ve.add_argument("--out", default=None, help="folder (default: RUN_DIR/pictures; with --pretrained "
                                                "runs/pretrained-NAME/pictures)")
    ve.set_defaults(func=cmd_viz_episode)

    pt = command(sub, "pretrained", "the shipped trained agents and their held-out figures")
    pt.add_argument("--json", action="store_true", help="their manifests (commands, datasets, figures) as JSON")
    pt.set_defaults(func=cmd_pretrained)

    qs = command(sub, "quickstart", "data, every stage, evaluation and a report on the tiny preset")
    qs.add_argument("--out", default=None, help="folder (default: a fresh runs/quickstart[-N])")
    qs.add_argument("--quiet", action="store_true", help="no progress bars")
    qs.set_defaults(func=cmd_quickstart)
    return parser


def main(argv=None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if getattr(args, "seed", 0) < 0:
        parser.error("--seed must be >= 0")
    if (getattr(args, "steps", 1) or 1) <= 0:
        parser.error("--steps must be positive")
    if getattr(args, "resolution", 1) <= 0:
        parser.error("--resolution must be positive")
    if getattr(args, "workers", 1) <= 0:
        parser.error("--workers must be positive")
    enable_compilation_cache()
    from mindjax.data.generate import WorkerLostError
    from mindjax.train.checkpoint import NonFiniteLossError
    from mindjax.train.loop import TrainingInterrupted
    from mindjax.train.restore import StageOrderError
    from mindjax.train.runs import RunLockedError

    try:
        return args.func(args)
    except TrainingInterrupted as e:
        print(f"mindjax {args.command}: interrupted: {e}; run the same command to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        what = ("; run the same command to resume" if args.func is cmd_train else
                "; the finished houses are kept: run the same command to resume" if args.func is cmd_data_generate
                else "")
        print(f"\nmindjax {args.command}: interrupted{what}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (NonFiniteLossError, WorkerLostError) as e:
        print(f"mindjax {args.command}: failed: {e}", file=sys.stderr)
        return EXIT_FAILED
    except (FileExistsError, ValueError, StageOrderError, RunLockedError) as e:
        # DatasetError and CheckpointConfigError are ValueErrors: their messages name the file / field
        print(f"mindjax {args.command}: error: {e}", file=sys.stderr)
        return EXIT_REFUSED


if __name__ == "__main__":
    sys.exit(main())
