"""Where dataset generation's time goes: one process, the phases of `process_house` timed.

    python benchmarks/generate_phases.py [--preset small] [--houses 10] [--first 0] [--seed 0] [--plain] [--json FILE]

Houses `first .. first+houses-1` of the preset (seed `seed`) are processed in this process, one
after the other, as a generate worker does (`mindjax.data.generate.process_house`), with timers
around its phases that block on their results (exclusive times: a nested phase's time is its
own; "recovery/expert/search" is the search of the recovery demonstrations). The expert's search
and replay are timed apart: a Demonstrator that jits them as one program runs them here as two
(the same computations). `--plain` times whole houses only, the code unwrapped (for before/after
comparisons). The first house includes compilation; the table (phases_s, phases_share) is over
the others (steady state). Phases:

- house:          generate_house and sample_questions (Python/NumPy)
- render:         the viewpoint candidates' renders for visibility (Demonstrator.visibility)
- expert/search:  the breadth-first searches of the questions' expert paths (plan_paths)
- expert/replay:  their replays in the physics, spawns and geodesic distances
- expert/fields, expert/clearance: the distance fields of the targets and the clearance field,
                  where solved once per house apart from the replay and the search
- expert:         the rest of Demonstrator.demonstrate (batching, padding, transfers)
- replay_check:   the final frames' visibility (_replayed; its renders under replay_check/render)
- recovery/...:   the same phases for the recovery demonstrations
- other:          the rest of process_house (to_arrays, nav_grid, candidate selection, output arrays)
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="small")
    ap.add_argument("--houses", type=int, default=10)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plain", action="store_true", help="time whole houses only, the code unwrapped")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    import jax
    from _common import environment, write_json

    from mindjax.data import generate as gen
    from mindjax.data import preset

    cfg = preset(args.preset)
    acc = collections.Counter()
    stack = []

    @contextlib.contextmanager
    def phase(name):
        # exclusive times under the path of enclosing phases ("recovery/expert"): what a phase's
        # nested phases take is charged to them, not to it
        path = "/".join([p for p, _ in stack[1:]] + [name])
        t0 = time.perf_counter()
        stack.append([name, 0.0])
        try:
            yield
        finally:
            _, inner = stack.pop()
            dt = time.perf_counter() - t0
            acc[path] += dt - inner
            if stack:
                stack[-1][1] += dt

    def wrap(obj, attr, name, block=False):
        fn = getattr(obj, attr)

        def wrapper(*a, **k):
            with phase(name):
                out = fn(*a, **k)
                return jax.block_until_ready(out) if block else out
        setattr(obj, attr, wrapper)

    stats = collections.Counter()
    demo = gen.demonstrator(cfg)
    if args.plain:
        return _plain(args, cfg, gen, write_json, environment)
    wrap(gen, "generate_house", "house", block=False)
    wrap(gen, "sample_questions", "house")
    wrap(demo, "visibility", "render")
    wrap(gen, "_replayed", "replay_check")
    wrap(gen, "_recovery_demos", "recovery")
    orig_demo = demo.demonstrate

    def demonstrate(scene, starts, targets):
        with phase("expert"):
            out = orig_demo(scene, starts, targets)
        stats["demos"] += len(starts)
        stats["demo_calls"] += -(-len(starts) // demo.episode_batch)
        return out

    demo.demonstrate = demonstrate
    _split_expert(demo, phase, stats)

    per_house = []
    for i in range(args.first, args.first + args.houses):
        before = dict(acc)
        t0 = time.perf_counter()
        with phase("process_house"):
            gen.process_house(cfg, args.seed, i)
        wall = time.perf_counter() - t0
        per_house.append({"index": i, "wall_s": wall, **{k: acc[k] - before.get(k, 0.0) for k in acc}})
        print(f"house {i}: {wall:.2f} s  " + "  ".join(f"{k} {acc[k] - before.get(k, 0.0):.2f}" for k in sorted(acc)),
              file=sys.stderr, flush=True)

    steady = per_house[1:] or per_house
    names = sorted({k for h in steady for k in h} - {"index", "wall_s"})
    total = sum(h["wall_s"] for h in steady)
    table = {("other" if k == "process_house" else k): sum(h.get(k, 0.0) for h in steady) for k in names}
    result = {
        "preset": args.preset, "houses": args.houses, "first": args.first, "seed": args.seed,
        "steady_houses": len(steady), "steady_total_s": total, "steady_per_house_s": total / len(steady),
        "first_house_s": per_house[0]["wall_s"],
        "phases_s": table, "phases_share": {k: v / total for k, v in table.items()},
        "counts": dict(stats), "per_house": per_house, **environment(),
    }
    write_json(args.json, result)


def _plain(args, cfg, gen, write_json, environment):
    walls = []
    for i in range(args.first, args.first + args.houses):
        t0 = time.perf_counter()
        gen.process_house(cfg, args.seed, i)
        walls.append(time.perf_counter() - t0)
        print(f"house {i}: {walls[-1]:.2f} s", file=sys.stderr, flush=True)
    steady = walls[1:] or walls
    write_json(args.json, {"preset": args.preset, "houses": args.houses, "first": args.first, "seed": args.seed,
                           "plain": True, "first_house_s": walls[0], "steady_total_s": sum(steady),
                           "steady_per_house_s": sum(steady) / len(steady), "wall_s": walls, **environment()})


def _split_expert(demo, phase, stats):
    """Time the expert's search and replay apart. A Demonstrator that runs both in one jitted
    program (`_demonstrate`) runs them here as two (the same computations, for the breakdown
    only); one that jits them apart (`_search`, `_replay`) has each call timed."""
    import jax

    def timed(name, fn):
        def wrapper(*a):
            with phase(name):
                out = jax.block_until_ready(fn(*a))
            return out
        return wrapper

    if hasattr(demo, "_demonstrate"):
        search_fn, replay_fn = demo._search_parts
        search, replay = timed("search", jax.jit(search_fn)), timed("replay", jax.jit(replay_fn))

        def both(scene, starts, targets):
            plan = search(scene, starts, targets)
            stats["search_layers"] += int(plan.n_actions.max())
            return replay(scene, plan, starts, targets)

        demo._demonstrate = both
    else:
        demo._search, demo._replay = timed("search", demo._search), timed("replay", demo._replay)
        for name in ("_fields", "_clearance"):  # what is solved once per house
            if hasattr(demo, name):
                setattr(demo, name, timed(name[1:], getattr(demo, name)))


if __name__ == "__main__":
    main()
