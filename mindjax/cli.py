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
                  [--variant pacman|mind|blindfold] [--size paper|small] [--from RUN_DIR] [--quiet]
        one training stage (perception, vae, imagery, qa, bc, dagger, a2c, reinforce) into a run folder;
        the same command again resumes it from its last checkpoint.

    mindjax eval --run RUN_DIR [--split test] [--stage a2c|reinforce|dagger|bc] [--driver agent|expert|random|forward]
                 [--spawn-heading expert|random] [--success-radius R]
        EQA, success and SPL metrics at T-10/30/50 as JSON and a Markdown table, in RUN_DIR/eval/.

    mindjax compare --a EVAL.json [...] --b EVAL.json [...] [--metric success] [--level all]
        the paired difference of two evaluations (files: one per seed), its 95% interval and verdict.

    mindjax viz episode --run RUN_DIR --question ID [--split test] [--level T-10] [--compare RUN_DIR]
        mental images between the real frames and the real frames k actions later that they imagine,
        a GIF with the imagined subgoal inset, top-down paths.

    mindjax quickstart [--out DIR]
        the whole pipeline on the tiny preset: data, every stage, evaluation and a report.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from mindjax.actions import STOP
from mindjax.data.config import PRESETS, SPLITS


def enable_compilation_cache():
    """JAX's persistent compilation cache, so a second run skips recompiling: in $MINDJAX_JAX_CACHE
    (default ~/.cache/mindjax/jax), unless this process has set JAX's cache directory already
    (JAX_COMPILATION_CACHE_DIR, or jax.config in the program calling mindjax), which is then kept.
    Switching it mid-process would lose the programs compiled so far: a program's cache key holds
    the directory (XLA's autotune folder inside it), so none compiled before would be found again."""
    import jax

    if not jax.config.jax_compilation_cache_dir:
        path = os.environ.get("MINDJAX_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "mindjax", "jax"))
        jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _pick_episode(house, rng):
    """A start pose and a target next to an object in another room (or the farthest free cell)."""
    import numpy as np

    centers = house.free_points()
    start = centers[rng.integers(len(centers))]
    start_room = house.room_at(*start)
    objs = [o for o in house.objects if o.room != start_room] or list(house.objects)
    if objs:
        o = objs[rng.integers(len(objs))]
        oc = np.array([(o.aabb[0] + o.aabb[3]) / 2, (o.aabb[1] + o.aabb[4]) / 2])
        target = centers[np.argmin(np.linalg.norm(centers - oc, axis=1))]
        what = f"the {o.color} {o.kind.replace('_', ' ')} in the {house.rooms[o.room].type.replace('_', ' ')}"
    else:
        target = centers[np.argmax(np.linalg.norm(centers - start, axis=1))]
        what = "the far end of the house"
    yaw = rng.uniform(-np.pi, np.pi)
    return np.array([start[0], start[1], yaw], np.float32), target.astype(np.float32), what


def cmd_demo(args) -> int:
    import jax
    import numpy as np
    from tqdm import tqdm

    from mindjax.train.runs import fresh_run_dir
    from mindjax.scenes import generate_house
    from mindjax.sim import CameraConfig, EnvConfig, Episode, EQAEnv
    from mindjax.sim.rollout import expert_plan, expert_policy, rollout
    from mindjax.viz import plot_topdown, save_frame_strip, save_gif

    out = fresh_run_dir(args.out or os.path.join("runs", "demo"), explicit=args.out is not None)
    t0 = time.time()
    steps = ["generate house", "compile + roll out", "write pictures"]
    bar = tqdm(total=len(steps), desc="demo", disable=args.quiet, unit="stage")
    bar.set_postfix_str(steps[0])
    house = generate_house(args.seed)
    rng = np.random.default_rng(args.seed)
    start, target, what = _pick_episode(house, rng)
    env = EQAEnv(EnvConfig(camera=CameraConfig(width=args.resolution, height=args.resolution), max_actions=args.steps))
    scene = house.to_arrays(env.config.physics.max_boxes)
    bar.update()
    bar.set_postfix_str(steps[1])

    @jax.jit  # the house is an argument, not a constant: one compile serves every house
    def run(key, scene, episode):
        state = env.reset(key, scene, episode)
        return rollout(env, expert_policy(expert_plan(env, state)), state, key, args.steps)

    final, traj = run(jax.random.key(args.seed), scene, Episode(start, target))
    traj = jax.tree_util.tree_map(np.asarray, traj)
    n = int(np.argmax(traj.done)) + 1 if traj.done.any() else args.steps
    poses = np.concatenate([traj.pose[:n], np.asarray(final.pose)[None]])
    frames = np.concatenate([traj.rgb[:n], np.asarray(final.obs.rgb)[None]])
    bar.update()
    bar.set_postfix_str(steps[2])
    plot_topdown(house, os.path.join(out, "topdown.png"), paths={"expert": poses}, target=target,
                 title=f"house {args.seed}: walk to {what}")
    save_frame_strip(os.path.join(out, "frames.png"), frames, columns=10, every=max(1, len(frames) // 40))
    save_gif(os.path.join(out, "episode.gif"), frames)
    names = ["forward", "turn_left", "turn_right", "stop"]
    summary = {
        "seed": args.seed, "rooms": [r.type for r in house.rooms], "objects": len(house.objects),
        "boxes": house.n_boxes, "target": what, "actions": int(n),
        "action_counts": {k: int((traj.action[:n] == i).sum()) for i, k in enumerate(names)},
        "d_0": float(np.asarray(traj.dist_to_target[0]) + np.asarray(traj.reward[0])) if n else None,
        "d_T": float(traj.dist_to_target[n - 1]), "stopped": bool(traj.done[:n].any() and traj.action[n - 1] == STOP),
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
    from mindjax.train.config import load_config, read_config_file

    overrides = read_config_file(args.config) if args.config else {}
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
                      init_from=args.init_from, cache_dir=args.cache_dir)
    print(json.dumps({"stage": args.stage, "run": os.path.abspath(args.run), **{k: entry[k] for k in (
        "final_step", "final_losses", "wall_time_s", "params_sha256")}}, sort_keys=True))
    return 0


def cmd_eval(args) -> int:
    from mindjax.data import load_dataset
    from mindjax.eval.evaluate import evaluate, load_agent, write_eval
    from mindjax.eval.metrics import check_success_radius

    try:  # refused before anything is loaded or written
        check_success_radius(args.success_radius)
    except ValueError as e:
        raise ValueError(f"--success-radius: {e}") from None
    if args.zero_imagination and (args.imagery or args.driver != "agent"):
        raise ValueError("--zero-imagination: the agent's own navigation only (--driver agent, without --imagery): "
                         "no other driver or evaluation reads the planner's imagination")
    if args.imagery:  # the world model alone: no navigator or answerer needed
        agent, params, info = load_agent(args.run, models=("vae", "imagery"))
    else:
        agent, params, info = load_agent(args.run, args.stage, need_navigator=args.driver == "agent",
                                         zero_imagination=args.zero_imagination)
    data = args.data or info["data"]
    if not data:
        raise ValueError(f"{args.run!r} does not record its dataset; pass --data DIR")
    if args.imagery:
        return _eval_imagery(args, agent, params, data)
    result = evaluate(agent, params, load_dataset(data), split=args.split, max_actions=args.max_actions,
                      batch_size=args.batch_size, seed=args.seed, driver=args.driver, progress=not args.quiet,
                      limit=args.limit, success_radius=args.success_radius, spawn_heading=args.spawn_heading)
    result.update(run=os.path.abspath(args.run), nav_stage=info["nav_stage"], variant=info["variant"],
                  untrained=info["untrained"], zero_imagination=agent.zero_imagination)
    paths = write_eval(args.run, result)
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


def _eval_imagery(args, agent, params, data) -> int:
    from mindjax.data import load_dataset
    from mindjax.eval.imagery import imagery_metrics, trained_ahead, write_imagery_eval

    ahead = trained_ahead(args.run) if args.ahead is None else args.ahead  # default: the k it trained for
    result = imagery_metrics(agent, params, load_dataset(data), split=args.split, ahead=ahead,
                             questions=args.questions, progress=not args.quiet)
    result.update(run=os.path.abspath(args.run), variant=agent.config.variant)
    paths = write_imagery_eval(args.run, result)
    keys = ("vae_recon_mse", "mean_frame_mse", "imagery_mse", "copy_mse", "imagery_nll", "copy_nll", "active_units",
            "latent_dim")
    print(json.dumps({"json": paths[0], "markdown": paths[1], **{k: result[k] for k in keys}}, sort_keys=True))
    return 0


def cmd_viz_episode(args) -> int:
    from mindjax.data.spawns import SPAWN_LEVELS
    from mindjax.eval.pictures import episode_pictures

    out = args.out or os.path.join(args.run, "pictures")
    others = {os.path.basename(os.path.normpath(r)): r for r in (args.compare or [])}
    res = episode_pictures(args.run, args.question, out, data=args.data, split=args.split,
                           level=SPAWN_LEVELS.index(args.level), others=others, max_actions=args.max_actions)
    print(json.dumps(res, sort_keys=True))
    return 0


def cmd_quickstart(args) -> int:
    from mindjax.quickstart import quickstart

    report = quickstart(args.out, explicit=args.out is not None, quiet=args.quiet)
    print(json.dumps(report, sort_keys=True))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="mindjax", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="walk an expert through a procedural house and write pictures")
    p.add_argument("--out", default=None, help="run folder (default: a fresh runs/demo[-N])")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=150, help="action budget of the episode")
    p.add_argument("--resolution", type=int, default=96, help="frame side in pixels")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_demo)
    data = sub.add_parser("data", help="the EQA dataset: generate, stats")
    dsub = data.add_subparsers(dest="data_command", required=True)
    g = dsub.add_parser("generate", help="generate (or resume) a dataset")
    g.add_argument("--preset", default="tiny", choices=list(PRESETS))
    g.add_argument("--out", required=True, help="dataset folder (never overwritten without --overwrite)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--workers", type=int, default=1, help="processes, parallel over houses")
    g.add_argument("--overwrite", action="store_true", help="replace an existing dataset in --out")
    g.add_argument("--no-balance", action="store_true", help="turn answer balancing off")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=cmd_data_generate)
    st = dsub.add_parser("stats", help="statistics of a dataset (verifies every file first)")
    st.add_argument("dir")
    st.add_argument("--json", action="store_true", help="one JSON object on stdout")
    st.set_defaults(func=cmd_data_stats)
    from mindjax.data.spawns import SPAWN_LEVELS
    from mindjax.eval.evaluate import EVAL_BATCH, SPAWN_HEADINGS
    from mindjax.eval.metrics import DEFAULT_SUCCESS_RADIUS
    from mindjax.train.agent import SIZES, VARIANTS
    from mindjax.train.registry import NAV_STAGES, STAGES

    tr = sub.add_parser("train", help="run (or resume) one training stage in a run folder")
    tr.add_argument("stage", choices=list(STAGES))
    tr.add_argument("--data", required=True, help="dataset folder (mindjax data generate)")
    tr.add_argument("--run", required=True, help="run folder: created, or resumed when it holds this run")
    tr.add_argument("--steps", type=int, default=None, help="updates (default: the stage config's)")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--config", default=None, help="JSON file of overrides, e.g. {\"bc.lr\": 1e-3, \"agent.size\": \"small\"}")
    tr.add_argument("--variant", default=None, choices=list(VARIANTS), help="default: the run's, else mind")
    tr.add_argument("--size", default=None, choices=list(SIZES), help="model sizes (default: the run's, else paper)")
    tr.add_argument("--from", dest="init_from", default=None, help="run folder to take finished earlier stages from")
    tr.add_argument("--quiet", action="store_true", help="no progress bar (metrics still go to metrics.jsonl)")
    tr.add_argument("--cache-dir", default=None,
                    help="keep the frozen-input cache (bc, qa, imagery) in files here; a later stage with the same "
                         "dataset, models and frozen checkpoint reads it (checked) instead of computing it again")
    tr.set_defaults(func=cmd_train)
    ev = sub.add_parser("eval", help="EQA metrics of a trained run at T-10/30/50")
    ev.add_argument("--run", required=True)
    ev.add_argument("--split", default="test", choices=list(SPLITS))
    ev.add_argument("--stage", default=None, choices=list(NAV_STAGES),
                    help=f"navigator (default: the first finished of {', '.join(NAV_STAGES)})")
    ev.add_argument("--driver", default="agent", choices=["agent", "expert", "random", "forward"])
    ev.add_argument("--data", default=None, help="dataset folder (default: the one the run trained on)")
    ev.add_argument("--max-actions", type=int, default=100)
    ev.add_argument("--batch-size", type=int, default=EVAL_BATCH, help="episodes in lockstep (default %(default)s)")
    ev.add_argument("--limit", type=int, default=None, help="N of the split's questions, evenly spaced over it (so over its houses)")
    ev.add_argument("--seed", type=int, default=0, help="the evaluation's randomness (random walker, random headings)")
    ev.add_argument("--success-radius", type=float, default=DEFAULT_SUCCESS_RADIUS, metavar="R",
                    help="metres: success is stopping within R of the target (default %(default)s)")
    ev.add_argument("--spawn-heading", default="expert", choices=list(SPAWN_HEADINGS),
                    help="expert: the paper's (the spawn faces along the expert's way in); random: the same "
                         "positions, a uniform heading from --seed (default %(default)s)")
    ev.add_argument("--zero-imagination", action="store_true",
                    help="a MIND run's navigator with its imagination zeroed: the planner reads zeros instead of the "
                         "imagery model's hidden state (the control for whether it uses what it imagines)")
    ev.add_argument("--quiet", action="store_true")
    ev.add_argument("--imagery", action="store_true",
                    help="the world model instead (mind): VAE reconstruction vs the mean frame, imagery vs copying "
                         "the present, active latent units; RUN/eval/<split>-imagery[-N].{json,md}")
    ev.add_argument("--questions", type=int, default=100, help="with --imagery: N of the split's questions, evenly spaced over its houses (0: all)")
    ev.add_argument("--ahead", type=int, default=None,
                    help="with --imagery: actions ahead the imagery predicts (default: the run's imagery.ahead)")
    ev.set_defaults(func=cmd_eval)
    cp = sub.add_parser("compare", help="paired difference of two evaluations with its 95%% interval and verdict")
    cp.add_argument("--a", nargs="+", required=True, metavar="EVAL_JSON", help="A's eval files (one per seed)")
    cp.add_argument("--b", nargs="+", required=True, metavar="EVAL_JSON", help="B's eval files (one per seed)")
    cp.add_argument("--metric", default="success", help="a per-episode metric (default %(default)s)")
    cp.add_argument("--level", default="all", choices=[*SPAWN_LEVELS, "all"])
    cp.add_argument("--lower-is-better", action="store_true", help="the claim 'A beats B' means lower (d_T, d_min)")
    cp.set_defaults(func=cmd_compare)
    viz = sub.add_parser("viz", help="pictures of a trained agent")
    vsub = viz.add_subparsers(dest="viz_command", required=True)
    ve = vsub.add_parser("episode", help="mental images, GIF with the imagined subgoal, top-down paths of one question")
    ve.add_argument("--run", required=True)
    ve.add_argument("--question", type=int, required=True, help="question index within the split")
    ve.add_argument("--split", default="test", choices=list(SPLITS))
    ve.add_argument("--level", default="T-10", choices=list(SPAWN_LEVELS), help="spawn")
    ve.add_argument("--compare", action="append", help="another run whose path is drawn too (repeatable)")
    ve.add_argument("--data", default=None)
    ve.add_argument("--max-actions", type=int, default=100)
    ve.add_argument("--out", default=None, help="folder (default: RUN_DIR/pictures)")
    ve.set_defaults(func=cmd_viz_episode)
    qs = sub.add_parser("quickstart", help="data, every stage, evaluation and a report on the tiny preset")
    qs.add_argument("--out", default=None, help="folder (default: a fresh runs/quickstart[-N])")
    qs.add_argument("--quiet", action="store_true")
    qs.set_defaults(func=cmd_quickstart)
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
    from mindjax.train.checkpoint import NonFiniteLossError
    from mindjax.train.restore import StageOrderError

    try:
        return args.func(args)
    except NonFiniteLossError as e:
        print(f"mindjax {args.command}: error: {e}", file=sys.stderr)
        return 3
    except (FileExistsError, ValueError, StageOrderError) as e:
        # DatasetError and CheckpointConfigError are ValueErrors: their messages name the file / field
        print(f"mindjax {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
