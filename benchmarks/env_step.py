"""Environment throughput: env steps/s of jax.jit(jax.vmap(env.step)) over a batch of different houses.

    python benchmarks/env_step.py --json FILE [--batches 1,16,64,256] [--steps N] [--repeats R]

A batch of B holds B different default houses (`generate_house(seed)` for the
first B seeds that generate, each `to_arrays(DEFAULT_MAX_BOXES)`), each with one episode
from a random free cell (random yaw) to a random free cell (NumPy seed 0),
its distance field precomputed with `make_episode`. The env is the default
`EQAEnv()` (64x64 camera) with `max_actions` raised so that no episode ends
during the run; actions are random forward / turn left / turn right (never
stop), drawn up front. One env step is physics (`mjx.step` substeps with the
contact slots) + camera (rgb, depth, segmentation) + geodesic reward.

steps/s at batch B is B * N over the median wall time of R repeats of N calls
of the compiled step, each fed the state it returned (after a warm-up repeat).
`compile_s` is the time of `jax.jit(jax.vmap(env.step)).lower(state, action).compile()`
at the target batch (64, or the largest batch asked for below it); the per-batch
compile times are extras.

The JSON (also printed to stdout) holds the fields outside checks read:
steps_per_s ({"1": ..., "16": ..., "64": ..., "256": ...}), compile_s and
resolution ("64x64"). The extras: ms_per_step (one batched call), the split
into physics_steps_per_s (`env.transition`: physics + reward, no camera) and
render_steps_per_s (`env.observe` alone), compile seconds per batch, the
target and whether it was met, versions and device.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time

with contextlib.redirect_stdout(sys.stderr):  # mujoco.mjx prints warp import notices to stdout
    import jax
    import jax.numpy as jnp
    import numpy as np

    from mindjax.scenes.generator import generate_house
    from mindjax.sim.env import EnvConfig, EQAEnv, make_episode
    from mindjax.actions import FORWARD, TURN_LEFT, TURN_RIGHT
    from mindjax.sim.physics import PhysicsConfig

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import environment, median_seconds, write_json  # noqa: E402

MAX_BOXES = PhysicsConfig().max_boxes  # 128
TARGET_BATCH = 64
TARGET_STEPS_PER_S = 1000.0


def parse_batches(text: str) -> list[int]:
    try:
        out = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise SystemExit(f"--batches: expected comma-separated positive integers, got {text!r}")
    if not out or any(b <= 0 for b in out):
        raise SystemExit(f"--batches: expected comma-separated positive integers, got {text!r}")
    return sorted(set(out))


def default_houses(n: int):
    """The first n default houses that generate (a few seeds fail in the generator; they are skipped)."""
    houses, seed = [], 0
    while len(houses) < n:
        try:
            houses.append(generate_house(seed))
        except ValueError as e:
            print(f"note: house seed {seed} does not generate ({e}); skipped", file=sys.stderr)
        seed += 1
    return houses


def episodes(houses, rng):
    starts, targets = [], []
    for h in houses:
        xy = h.free_points()
        s = xy[rng.integers(len(xy))]
        starts.append([s[0], s[1], rng.uniform(-np.pi, np.pi)])
        targets.append(xy[rng.integers(len(xy))])
    return jnp.asarray(starts, jnp.float32), jnp.asarray(targets, jnp.float32)


def stack(trees):
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


def block(tree):
    jax.block_until_ready(tree)
    return tree


def bench_batch(env, houses, batch, steps, repeats, seed=0):
    rng = np.random.default_rng(seed)
    scenes = stack([h.to_arrays(MAX_BOXES) for h in houses[:batch]])
    starts, targets = episodes(houses[:batch], rng)
    pool = block(jax.jit(jax.vmap(make_episode))(scenes, starts, targets))
    keys = jax.random.split(jax.random.key(seed), batch)
    state = block(jax.jit(jax.vmap(env.reset))(keys, scenes, pool))
    acts = jnp.asarray(rng.choice([FORWARD, FORWARD, TURN_LEFT, TURN_RIGHT], size=(steps, batch)), jnp.int32)
    acts = block(list(acts))  # one device array per step, sliced before any timing

    t0 = time.perf_counter()
    lowered = jax.jit(jax.vmap(env.step)).lower(state, acts[0])
    t1 = time.perf_counter()
    step = lowered.compile()
    t2 = time.perf_counter()

    def run_full():
        nonlocal state
        s = state
        for a in acts:
            s = step(s, a)
        state = block(s)

    # warm-up, keeping the poses walked: the camera alone is timed along the same trajectory
    walked, s = [], state
    for a in acts:
        s = step(s, a)
        walked.append(s.pose)
    state = block(s)
    poses = walked
    full_s, full_times = median_seconds(run_full, repeats)

    # the split: physics + reward alone (the observation is carried, not rendered) and the camera alone
    transition = jax.jit(jax.vmap(env.transition)).lower(state, acts[0]).compile()
    observe = jax.jit(jax.vmap(env.observe)).lower(state.scene, state.pose).compile()
    phys_state = state

    def run_physics():
        nonlocal phys_state
        s = phys_state
        for a in acts:
            s = transition(s, a)
        phys_state = block(s)

    def run_render():
        out = None
        for p in poses:
            out = observe(state.scene, p)
        block(out)

    run_physics()
    phys_s, _ = median_seconds(run_physics, repeats)
    run_render()
    render_s, _ = median_seconds(run_render, repeats)

    done = np.asarray(state.done)
    assert not done.any(), "an episode ended during the benchmark"
    assert np.isfinite(np.asarray(state.reward)).all()
    n = batch * steps
    return {
        "steps_per_s": n / full_s,
        "ms_per_step": 1e3 * full_s / steps,
        "physics_steps_per_s": n / phys_s,
        "render_steps_per_s": n / render_s,
        "lower_s": t1 - t0,
        "xla_compile_s": t2 - t1,
        "compile_s": t2 - t0,
        "repeat_s": full_times,
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", default=None, help="write the JSON here (it is printed to stdout as well)")
    p.add_argument("--batches", default="1,16,64,256", help="comma-separated batch sizes (default 1,16,64,256)")
    p.add_argument("--steps", type=int, default=20, help="env steps per timed repeat (default 20)")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats per batch, median reported (default 5)")
    args = p.parse_args(argv)
    if args.steps <= 0 or args.repeats <= 0:
        raise SystemExit("--steps and --repeats must be positive")
    batches = parse_batches(args.batches)

    env = EQAEnv(EnvConfig(max_actions=10**9))  # no episode ends inside the benchmark
    cam = env.config.camera
    houses = default_houses(max(batches))
    per_batch = {}
    t_start = time.perf_counter()
    for b in batches:
        per_batch[str(b)] = r = bench_batch(env, houses, b, args.steps, args.repeats)
        print(f"batch {b}: {r['steps_per_s']:.0f} steps/s ({r['ms_per_step']:.1f} ms/step), "
              f"physics {r['physics_steps_per_s']:.0f}/s, render {r['render_steps_per_s']:.0f}/s, "
              f"compile {r['compile_s']:.1f} s", file=sys.stderr, flush=True)

    below = [b for b in batches if b <= TARGET_BATCH]
    compile_batch = str(max(below) if below else min(batches))
    target = per_batch.get(str(TARGET_BATCH), {}).get("steps_per_s")
    result = {
        "steps_per_s": {k: v["steps_per_s"] for k, v in per_batch.items()},
        "compile_s": per_batch[compile_batch]["compile_s"],
        "resolution": f"{cam.width}x{cam.height}",
        "compile_batch": int(compile_batch),
        "ms_per_step": {k: v["ms_per_step"] for k, v in per_batch.items()},
        "physics_steps_per_s": {k: v["physics_steps_per_s"] for k, v in per_batch.items()},
        "render_steps_per_s": {k: v["render_steps_per_s"] for k, v in per_batch.items()},
        "compile_s_per_batch": {k: v["compile_s"] for k, v in per_batch.items()},
        "lower_s_per_batch": {k: v["lower_s"] for k, v in per_batch.items()},
        "target": {"batch": TARGET_BATCH, "steps_per_s": TARGET_STEPS_PER_S,
                   "met": None if target is None else bool(target >= TARGET_STEPS_PER_S)},
        "steps": args.steps,
        "repeats": args.repeats,
        "max_boxes": MAX_BOXES,
        "houses": len(houses),
        "house_seeds": [houses[0].seed, houses[-1].seed],
        "total_s": time.perf_counter() - t_start,
        **environment(),
    }
    write_json(args.json, result)


if __name__ == "__main__":
    main()
