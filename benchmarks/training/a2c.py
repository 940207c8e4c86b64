"""The a2c update's env frames/s, against the env alone stepping the same batch.

One update = a rollout of T = a2c.max_actions lockstep steps of B envs (every env is stepped and
rendered at every step; a finished episode stays frozen but is still computed) + the gradient of
the loss + Adam. env frames per update = B * T. Before each timed repeat the env-only baseline of
the same batch (training/env_only.py) runs both ways, scan and per-call, so that all three see
the same machine load.

JSON `a2c` (the paper size; another size under `<size>.a2c`): {variant: {B: {
  "env_frames_per_s": B * T / median seconds per update,
  "env_share": median env-only scan / median update, "network_share": 1 - env_share,
  "ratio_vs_env_only": env_frames_per_s / the scan's steps/s (equal to env_share: both count B * T),
  "ratio_vs_env_step_py": the same against the per-call steps/s,
  "goal_met": ratio_vs_env_step_py >= GOAL_RATIO, "goal_met_vs_scan": ratio_vs_env_only >= GOAL_RATIO,
  "update_s", "updates_per_s", "compile_s" (first call: trace + compile + one run),
  "compiled_before" (the process had compiled this program already: compile_s is one run),
  "frames_per_update", "env_only_s", "env_only_steps_per_s", "env_step_py_s",
  "env_step_py_steps_per_s", "episode_length" (mean, from the update's metric),
  "active_share" = episode_length / T (the share of the frames that belong to running episodes:
  fresh weights stop early, the planner's stop has probability ~1/4), "active_env_frames_per_s",
  "loader_s" (median seconds to build and place one batch), "target_fields_s" and
  "target_fields_mb" (the split's distance fields, solved before the clock), "repeat_s",
  "env_only_repeat_s", "env_step_py_repeat_s", "return" (mean episode return)}}}.

JSON `goal`: {"ratio": GOAL_RATIO, "against", "per_config": {"<size>/<variant>/<B>":
{"ratio_vs_env_step_py", "ratio_vs_env_only", "met"}}, "all_met"}.
"""

from __future__ import annotations

import statistics

import numpy as np

from .common import Update, each_config, timed_updates
from .env_only import EnvOnlyPool

GOAL_RATIO = 1.0 / 3.0  # a2c env frames/s >= a third of env_step.py's steps/s at the same batch

NOTES = [
    "a2c env frames per update = batch * max_actions: every env is stepped and rendered at each lockstep step, "
    "a finished episode stays frozen but is still computed; active_share = mean episode_length / max_actions",
    "fresh (untrained) weights: the throughput is that of trained ones, but episodes end early "
    "(the stop action is sampled), so active_share is low",
    "env_share = env-only rollout (lax.scan of vmapped env.step, same houses, batch and length) / a2c update, "
    "repeats interleaved; ratio_vs_env_only equals env_share by construction; network_share = 1 - env_share "
    "is below 0 when the env-only timing exceeds the update's, which only the host's noise does (tiny shapes, "
    "few repeats)",
    "env-only per_call = benchmarks/env_step.py's way (compiled vmapped env.step called per step from Python), "
    "on the dataset's houses, timed next to each update; the goal is checked against it (goal_met), "
    "and against the scan (goal_met_vs_scan)",
]


def bench_a2c(variant, size, batch, ds, args, env_only):
    u = Update("a2c", variant, size, batch, ds, args.max_actions)
    compile_s, compiled_before = u.first_call()
    u.metrics.clear()
    upd, base, loader = timed_updates(u, args.steps, args.repeats, env_only.baselines())
    env_only.record(base)
    T = u.ctx.config.max_actions
    update_s, env_s, call_s = statistics.median(upd), statistics.median(base["scan"]), statistics.median(base["per_call"])
    ep_len = float(np.mean([m["episode_length"] for m in u.metrics]))
    fps = u.frames / update_s
    return {
        "env_frames_per_s": fps,
        "env_share": env_s / update_s,
        "network_share": 1.0 - env_s / update_s,
        "ratio_vs_env_only": fps / (batch * T / env_s),
        "ratio_vs_env_step_py": fps / (batch * T / call_s),
        "goal_met": bool(fps / (batch * T / call_s) >= GOAL_RATIO),
        "goal_met_vs_scan": bool(fps / (batch * T / env_s) >= GOAL_RATIO),
        "update_s": update_s,
        "updates_per_s": 1.0 / update_s,
        "compile_s": compile_s,
        "compiled_before": compiled_before,
        "frames_per_update": u.frames,
        "env_only_s": env_s,
        "env_only_steps_per_s": batch * T / env_s,
        "env_step_py_s": call_s,
        "env_step_py_steps_per_s": batch * T / call_s,
        "episode_length": ep_len,
        "active_share": ep_len / T,
        "active_env_frames_per_s": fps * ep_len / T,
        "loader_s": statistics.median(loader),
        "target_fields_s": u.fields.solve_s, "target_fields_mb": u.fields.nbytes / 2**20,
        "repeat_s": upd,
        "env_only_repeat_s": base["scan"],
        "env_step_py_repeat_s": base["per_call"],
        "return": float(np.mean([m["return"] for m in u.metrics])),
    }


def run(args, ds, sizes, variants, batches, env_only: EnvOnlyPool) -> dict:
    """{size: {variant: {B: the a2c entry}}}."""
    return each_config(
        sizes, variants, batches, lambda v, size, b: bench_a2c(v, size, b, ds, args, env_only.get(b, v, size)),
        lambda size, v, b, r: f"a2c {size} {v} B={b}: {r['env_frames_per_s']:.0f} env frames/s "
        f"({r['update_s']:.2f} s/update), env-only {r['env_only_steps_per_s']:.0f} steps/s, "
        f"env share {r['env_share']:.2f}, active {r['active_share']:.2f}, compile {r['compile_s']:.1f} s")


def goal(a2c: dict) -> dict:
    """The JSON `goal` of the a2c entries {size: {variant: {B: ...}}}."""
    per_config = {f"{size}/{variant}/{b}": {"ratio_vs_env_step_py": r["ratio_vs_env_step_py"],
                                           "ratio_vs_env_only": r["ratio_vs_env_only"], "met": r["goal_met"]}
                  for size, per_variant in a2c.items() for variant, per_b in per_variant.items()
                  for b, r in per_b.items()}
    return {"ratio": GOAL_RATIO, "against": "the env-only per-call rollout timed next to each update "
            "(benchmarks/env_step.py's way; env_step_py_steps_per_s of each config)",
            "per_config": per_config, "all_met": bool(per_config) and all(g["met"] for g in per_config.values())}
