"""Physics soak: does the body ever enter a box under load?

    python benchmarks/soak.py --json FILE [--houses 32] [--actions 100000] [--forward-share 0.7] [--seed 0]

The first `--houses` default houses that generate (`generate_house(seed)`,
each `to_arrays(DEFAULT_MAX_BOXES)`) each walk `ceil(actions / houses)`
random actions (`mindjax.sim.soak`: forward with probability
`--forward-share`, else a left or right turn, never stop) from a random free
cell with a random yaw (NumPy seed `--seed`), all in ONE jitted, vmapped
`lax.scan` of `Physics.act` (no Python per action). After every action the
agent centre's 2-D distance to the nearest blocking box footprint is taken
(`Physics.clearance`, the boxes the contact slots pick from).

The JSON (also printed to stdout): min_clearance_m (the minimum over every
house and action), target_m (0.198: at most 2 mm into the 0.2 m body) and
met, penetration_m (agent_radius - min_clearance_m, 0 if clear), actions,
houses, steps_per_house, forward_share (measured over the actions walked),
seconds (the compiled soak's wall time), compile_s, actions_per_s, where the
worst case was (house seed, action index, pose), every house's minimum,
the physics config, versions and device. min_substep_clearance_m is the
same minimum over the poses inside actions (after each `mjx.step` substep),
which no observation is made in: for the record, not held to the target.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import os
import sys
import time

with contextlib.redirect_stdout(sys.stderr):  # mujoco.mjx prints warp import notices to stdout
    import jax
    import jax.numpy as jnp
    import numpy as np

    from mindjax.sim.physics import Physics, PhysicsConfig
    from mindjax.sim.soak import FORWARD_SHARE, make_soak, start_poses, summarize

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import environment, write_json  # noqa: E402
from env_step import default_houses, stack  # noqa: E402

TARGET_M = 0.198  # the agent's centre stays at least this far from every box footprint


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", default=None, help="write the JSON here (it is printed to stdout as well)")
    p.add_argument("--houses", type=int, default=32, help="houses in the batch (default 32)")
    p.add_argument("--actions", type=int, default=100_000, help="actions in all, split evenly over the houses (default 100000)")
    p.add_argument("--forward-share", type=float, default=FORWARD_SHARE, help=f"chance of a forward (default {FORWARD_SHARE})")
    p.add_argument("--seed", type=int, default=0, help="seed of the start poses and the actions (default 0)")
    args = p.parse_args(argv)
    if args.houses <= 0 or args.actions <= 0:
        raise SystemExit("--houses and --actions must be positive")
    if not 0.0 <= args.forward_share <= 1.0:
        raise SystemExit("--forward-share must be in [0, 1]")

    config = PhysicsConfig()
    physics = Physics(config)
    houses = default_houses(args.houses)
    steps = math.ceil(args.actions / args.houses)
    scenes = stack([h.to_arrays(config.max_boxes) for h in houses])
    starts = jnp.asarray(start_poses(houses, np.random.default_rng(args.seed)))
    key = jax.random.key(args.seed)
    soak = make_soak(physics, steps, args.forward_share)

    t0 = time.perf_counter()
    compiled = soak.lower(scenes, starts, key).compile()
    t1 = time.perf_counter()
    out = jax.block_until_ready(compiled(scenes, starts, key))
    t2 = time.perf_counter()

    s = summarize(out)
    worst = s["min_clearance_m"]
    result = {
        "min_clearance_m": worst,
        "target_m": TARGET_M,
        "met": bool(worst >= TARGET_M),
        "penetration_m": max(0.0, config.agent_radius - worst),
        "min_substep_clearance_m": s["min_substep_clearance_m"],
        "actions": s["actions"],
        "houses": s["houses"],
        "steps_per_house": steps,
        "forward_share": s["forward_share"],
        "seconds": t2 - t1,
        "compile_s": t1 - t0,
        "actions_per_s": s["actions"] / (t2 - t1),
        "worst": {"house_seed": houses[s["worst_house"]].seed, "action": s["worst_action"], "pose": s["worst_pose"]},
        "per_house_min_m": {str(h.seed): v for h, v in zip(houses, s["per_house_min_m"])},
        "physics": dataclasses.asdict(config),
        "seed": args.seed,
        **environment(),
    }
    print(f"soak: {s['actions']} actions in {s['houses']} houses, min clearance {worst:.4f} m "
          f"(target {TARGET_M}: {'met' if result['met'] else 'NOT met'}), {result['seconds']:.1f} s "
          f"+ {result['compile_s']:.1f} s compile", file=sys.stderr, flush=True)
    write_json(args.json, result)


if __name__ == "__main__":
    main()
