"""The bc update's frames/s: behaviour cloning renders B * bc.window frames at the expert poses
(no physics) in every update (`bc.cache` off: the cached update is in training/cache.py).

JSON `bc` (the paper size; another size under `<size>.bc`): {variant: {B: {
  "env_frames_per_s": B * window / median seconds per update, "update_s", "updates_per_s",
  "compile_s" (first call: trace + compile + one run), "compiled_before" (the process had
  compiled this program already: compile_s is one run), "frames_per_update", "window",
  "loader_s" (median seconds to build and place one batch), "repeat_s"}}}.
"""

from __future__ import annotations

import statistics

from .common import Update, each_config

from _common import median_seconds


def bench_bc(variant, size, batch, ds, args):
    u = Update("bc", variant, size, batch, ds, args.max_actions)
    compile_s, compiled_before = u.first_call()
    built = [u.next_batch(i) for i in range(args.steps * args.repeats)]  # no baseline: batches up front
    loader = [dt for _, dt in built]
    chunks = iter([[b for b, _ in built[i:i + args.steps]] for i in range(0, len(built), args.steps)])
    total_s, totals = median_seconds(lambda: u.run(next(chunks)), args.repeats)
    update_s, upd = total_s / args.steps, [t / args.steps for t in totals]
    return {
        "env_frames_per_s": u.frames / update_s,
        "update_s": update_s,
        "updates_per_s": 1.0 / update_s,
        "compile_s": compile_s,
        "compiled_before": compiled_before,
        "frames_per_update": u.frames,
        "window": u.ctx.config.window,
        "loader_s": statistics.median(loader),
        "repeat_s": upd,
    }


def run(args, ds, sizes, variants, batches) -> dict:
    """{size: {variant: {B: the bc entry}}}."""
    return each_config(
        sizes, variants, batches, lambda v, size, b: bench_bc(v, size, b, ds, args),
        lambda size, v, b, r: f"bc {size} {v} B={b}: {r['env_frames_per_s']:.0f} frames/s "
        f"({r['update_s']:.2f} s/update), compile {r['compile_s']:.1f} s")
