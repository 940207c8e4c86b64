"""Training throughput: env frames/s of the a2c and bc updates, the env's share of the a2c time,
the frozen-input cache's speedup, and every stage's update split into its parts.

    python benchmarks/train_throughput.py [--json FILE] [--data DIR] [--batches 16] [--repeats 3]
                                          [--steps 1] [--max-actions 50] [--sizes paper [small]]
                                          [--stage-batches 16 64] [--markdown FILE]

Every update is the training loop's: built with its own program builder (`jitted_update`), its
state, frozen models and batches made as `mindjax.train.loop.build_stage` makes them
(benchmarks/training/common.py). The benchmarks, one module each under benchmarks/training/,
whose docstrings say what they measure and the JSON fields they write:

    a2c.py        `a2c`, `goal`  a2c env frames/s against the env alone (env_only.py: `env_only`)
    breakdown.py  `breakdown`    where an a2c update's time goes: env, acting networks, r_m, loss
    bc.py         `bc`           the bc update's frames/s
    cache.py      `cache`, `cache_speedup`  bc, qa and imagery with the frozen-input cache and without
    stages.py     `stages`, `stages_markdown`  every stage's update and the shares of its parts

A size other than paper (`--sizes ... small`) puts its a2c, bc and breakdown under `<size>` in the
JSON ({"small": {"a2c", "bc", "breakdown"}}); `cache` and `stages` are keyed by size themselves.
Besides those sections the JSON (also printed to stdout) holds "environment", "settings" (the
flags), "dataset", "notes" and "total_s". The steady-state times are medians over --repeats
repeats of --steps updates each, after a first call (`compile_s`: trace + compile + one run; with
JAX's persistent compilation cache, mindjax.cli.enable_compilation_cache, a rerun reads it from
the cache). Without --data the tiny preset is generated (seed 0) into
~/.cache/mindjax/bench-data-tiny (reused when it is there).

With no arguments it measures the paper-size agent at batch 16 for pacman and mind: a2c, the
breakdown, bc and the cache (10 to 13 minutes on 2 shared cores, cold compilation cache); the
per-stage page compiles every stage and runs only when asked (--stage-batches 16 64 for the page
at 16 and 64).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax

from mindjax.cli import enable_compilation_cache
from mindjax.train.registry import STAGE_DEFS

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import bench_data, environment, parse_ints, write_json  # noqa: E402
from training import a2c, bc, breakdown, cache, stages  # noqa: E402
from training.common import RESOLUTION  # noqa: E402
from training.env_only import EnvOnlyPool  # noqa: E402

NOTES = [
    "compile_s = the first call's wall time (trace + compile + one run); with the persistent compilation cache "
    "a rerun reads the executable from it; compiled_before: this process had compiled the program already "
    "(the loop's builder makes one program per stage and config), so compile_s is one run",
    "the machine may be shared: compare numbers of one run only (baselines are in the same process)",
]


def parse_args(argv):
    # the docstring's first paragraph says what it measures, its last what a run without arguments does
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.strip().split("\n\n")[-1])
    p.add_argument("--json", default=None, help="write the JSON here (it is printed to stdout as well)")
    p.add_argument("--data", default=None, help="dataset folder (default: the tiny preset, generated once and cached)")
    p.add_argument("--batches", nargs="*", default=["16"], help="a2c batch sizes (default 16; none to skip a2c)")
    p.add_argument("--bc-batches", nargs="+", default=None, help="bc batch sizes (default: --batches)")
    p.add_argument("--breakdown-batches", nargs="*", default=["16"],
                   help="batches of the rollout / per-part breakdown (default 16; none to skip)")
    p.add_argument("--variants", nargs="+", default=["pacman", "mind"], choices=["pacman", "mind", "blindfold"])
    p.add_argument("--sizes", nargs="+", default=["paper"], choices=["paper", "small"],
                   help="agent sizes (default paper; 'small' goes under 'small' in the JSON)")
    p.add_argument("--max-actions", type=int, default=50, help="a2c.max_actions T of the rollout (default 50, the config's)")
    p.add_argument("--steps", type=int, default=1, help="updates per timed repeat (default 1)")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats, median reported (default 3)")
    p.add_argument("--no-bc", action="store_true", help="skip the bc stage")
    p.add_argument("--cache-batches", nargs="+", default=["16"],
                   help="batches of the cached vs uncached bc / qa / imagery updates (default 16)")
    p.add_argument("--cache-stages", nargs="+", default=list(cache.CACHED_STAGES), choices=cache.CACHED_STAGES,
                   help="stages of the cached vs uncached comparison (default: all three)")
    p.add_argument("--no-cache", action="store_true", help="skip the cached vs uncached comparison")
    p.add_argument("--stage-batches", nargs="*", default=[],
                   help="batches of the per-stage page: every stage's update and the shares of its parts "
                        "(default none: the page compiles every stage at each batch, far past ten minutes on 2 cores; "
                        "16 64 for the page at both)")
    p.add_argument("--stages", nargs="+", default=list(STAGE_DEFS), choices=list(STAGE_DEFS),
                   help="stages of the per-stage page (default: all)")
    p.add_argument("--markdown", default=None, help="write the per-stage page as a Markdown table here")
    args = p.parse_args(argv)
    if args.steps <= 0 or args.repeats <= 0 or args.max_actions <= 0:
        raise SystemExit("--steps, --repeats and --max-actions must be positive")
    args.batches = parse_ints(args.batches, "--batches")
    args.bc_batches = [] if args.no_bc else parse_ints(args.bc_batches or args.batches, "--bc-batches")
    args.breakdown_batches = parse_ints(args.breakdown_batches, "--breakdown-batches")
    args.cache_batches = [] if args.no_cache else parse_ints(args.cache_batches, "--cache-batches")
    args.stage_batches = parse_ints(args.stage_batches, "--stage-batches")
    return args


def by_size(per_size: dict, name: str, result: dict) -> None:
    """Each size's `name` section where the JSON keeps it: the paper size's at the top, another's
    under the size."""
    for size, section in per_size.items():
        (result if size == "paper" else result[size])[name] = section


def main(argv=None):
    args = parse_args(argv)
    enable_compilation_cache()
    t_start = time.perf_counter()
    ds, data_path, generated = bench_data(args.data)
    result = {
        "environment": environment(),
        "settings": {
            "resolution": f"{RESOLUTION}x{RESOLUTION}", "max_actions": args.max_actions, "batches": args.batches,
            "bc_batches": args.bc_batches, "breakdown_batches": args.breakdown_batches, "variants": args.variants,
            "sizes": args.sizes, "steps": args.steps, "repeats": args.repeats,
            "cache_batches": args.cache_batches, "cache_stages": args.cache_stages,
            "stage_batches": args.stage_batches, "stages": args.stages,
            "compilation_cache": jax.config.jax_compilation_cache_dir,
        },
        "dataset": {"path": data_path, "preset": ds.config.preset, "generated_now": generated,
                    "train_questions": len(ds["train"]), "max_actions": int(ds.config.max_actions)},
        "env_only": {}, "a2c": {}, "bc": {}, "breakdown": {}, "cache": {},
        **{size: {"a2c": {}, "bc": {}, "breakdown": {}} for size in args.sizes if size != "paper"},
    }
    env_only = EnvOnlyPool(ds, args.max_actions)
    run_a2c = a2c.run(args, ds, args.sizes, args.variants, args.batches, env_only)
    by_size(run_a2c, "a2c", result)
    by_size(breakdown.run(args, ds, args.sizes, args.variants, args.breakdown_batches, env_only), "breakdown", result)
    by_size(bc.run(args, ds, args.sizes, args.variants, args.bc_batches), "bc", result)
    result["cache"], speedup = cache.run(args, ds, args.sizes, args.variants, args.cache_stages,
                                          args.cache_batches)
    result["stages"] = stages.run(args, ds, args.sizes, args.variants, args.stages, args.stage_batches, env_only)
    if result["stages"]:
        result["stages_markdown"] = stages.table(result["stages"])
        if args.markdown:
            with open(args.markdown, "w") as f:
                f.write(result["stages_markdown"] + "\n")
    if args.cache_batches:
        result["cache_speedup"] = speedup
    result["env_only"] = env_only.summary()
    result["goal"] = a2c.goal(run_a2c)
    result["notes"] = a2c.NOTES + breakdown.NOTES + cache.NOTES + NOTES
    result["total_s"] = time.perf_counter() - t_start
    write_json(args.json, result)


if __name__ == "__main__":
    main()
