"""Physics soak: >= 100,000 random actions over 32 houses in one vmapped scan; how close the body came.

    python benchmarks/physics_soak.py --json FILE [--houses 32] [--steps 3125] [--seed 0]

The first `--houses` default houses that generate (`generate_house(seed)`), one agent each, start on
a random free navigation cell with a random yaw and carry out `--steps` actions drawn uniformly
from forward, forward, forward, turn left, turn right (never stop): a random walk spends most of its
forwards pressed against a wall or a piece of furniture. Only the physics runs (`Physics.act`, no
camera), all houses and steps in one jitted `lax.scan` under `vmap` (mindjax.sim.soak).

`worst_clearance_m` is the smallest 2-D distance, over every pose of every walk, from the agent's
centre to the footprint of a box reaching into its height, measured in float64 NumPy
(`mindjax.sim.soak.body_clearance`). The body (radius 0.2 m) never entered a box when it is at least
0.2; the target is >= 0.198 m. Extras: per-house worst clearances, the share of forwards that moved
less than 0.2 m (pressed against something) and that moved the full 0.25 m (open floor), actions/s
of the compiled walk, compile seconds, versions and device.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time

with contextlib.redirect_stdout(sys.stderr):  # mujoco.mjx prints warp import notices to stdout
    import jax
    import numpy as np

    from mindjax.scenes.config import AGENT_RADIUS, CONTACT_SKIN
    from mindjax.sim.physics import FORWARD, Physics, PhysicsConfig
    from mindjax.sim.soak import body_clearance, random_actions, random_starts, soak_walk

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import environment, write_json  # noqa: E402
from env_step import default_houses, stack  # noqa: E402

TARGET_M = 0.198


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", default=None, help="write the JSON here (it is printed to stdout as well)")
    p.add_argument("--houses", type=int, default=32)
    p.add_argument("--steps", type=int, default=3125, help="actions per house (default 3125: 100,000 in all)")
    p.add_argument("--seed", type=int, default=0, help="NumPy seed of the starts and actions")
    args = p.parse_args(argv)
    if args.houses <= 0 or args.steps <= 0:
        raise SystemExit("--houses and --steps must be positive")
    physics = Physics(PhysicsConfig())
    houses = default_houses(args.houses)
    scenes = stack([h.to_arrays(physics.config.max_boxes) for h in houses])
    rng = np.random.default_rng(args.seed)
    starts = random_starts(houses, rng)
    actions = random_actions(rng, args.houses, args.steps)
    t0 = time.perf_counter()
    poses = jax.block_until_ready(soak_walk(physics, scenes, starts, actions))  # compile + first walk
    t1 = time.perf_counter()
    poses = np.asarray(jax.block_until_ready(soak_walk(physics, scenes, starts, actions)), float)
    t2 = time.perf_counter()
    clearance = body_clearance(houses, poses)
    moved = np.linalg.norm(np.diff(poses[:, :, :2], axis=1), axis=-1)[actions == FORWARD]
    worst = float(clearance.min())
    result = {
        "worst_clearance_m": worst,
        "actions": int(actions.size),
        "houses": len(houses),
        "steps": args.steps,
        "target_m": TARGET_M,
        "met": bool(worst >= TARGET_M),
        "body_radius_m": AGENT_RADIUS,
        "contact_skin_m": CONTACT_SKIN,
        "worst_house_seed": int(houses[int(np.argmin(clearance))].seed),
        "per_house_worst_m": [round(float(c), 5) for c in clearance],
        "forward_pressed_fraction": float((moved < 0.2).mean()),
        "forward_full_fraction": float((moved > 0.249).mean()),
        "actions_per_s": actions.size / (t2 - t1),
        "compile_and_first_walk_s": t1 - t0,
        "seed": args.seed,
        **environment(),
    }
    write_json(args.json, result)


if __name__ == "__main__":
    main()
