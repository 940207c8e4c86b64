"""The `mindjax` command.

    mindjax demo [--out DIR] [--seed S] [--steps N]
        generate a house, walk the geodesic expert from a start to an object,
        and write pictures: a top-down map with the path, a strip and a GIF of
        the egocentric frames, and summary.json.

    mindjax data generate --preset tiny --out DIR [--seed S] [--workers N] [--overwrite]
        generate the EQA dataset (questions, expert paths, spawns) into DIR;
        deterministic, parallel over houses, resumable (run it again after a kill).

    mindjax data stats DIR [--json]
        counts, answer entropy, blindfold accuracy, expert path lengths, drops.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def enable_compilation_cache():
    """JAX's persistent compilation cache, so a second run skips recompiling."""
    import jax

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

    from mindjax.rundir import fresh_run_dir
    from mindjax.scenes import generate_house
    from mindjax.sim import CameraConfig, EnvConfig, Episode, EQAEnv
    from mindjax.sim.rollout import expert_policy, rollout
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
        return rollout(env, expert_policy(env), state, key, args.steps)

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
        "d_T": float(traj.dist_to_target[n - 1]), "stopped": bool(traj.done[:n].any() and traj.action[n - 1] == 3),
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
    g.add_argument("--preset", default="tiny", choices=["tiny", "small", "paper"])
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
    args = parser.parse_args(argv)
    if getattr(args, "seed", 0) < 0:
        parser.error("--seed must be >= 0")
    if getattr(args, "steps", 1) <= 0:
        parser.error("--steps must be positive")
    if getattr(args, "resolution", 1) <= 0:
        parser.error("--resolution must be positive")
    if getattr(args, "workers", 1) <= 0:
        parser.error("--workers must be positive")
    enable_compilation_cache()
    try:
        return args.func(args)
    except (FileExistsError, ValueError) as e:
        # DatasetError is a ValueError: its message names the damaged file
        print(f"mindjax {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
