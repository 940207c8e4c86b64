"""Cached against uncached: the bc, qa and imagery updates (--cache-stages) with their frozen inputs
computed once and without (at --cache-batches).

The same stage config with `<stage>.cache` on (its frozen inputs over the split built once,
`mindjax.train.cache.build_cache`) and off (render + frozen encoders inside every update), repeats
alternating (one of each, then again) so that both see the same machine load. bc runs for every
variant; qa and imagery read no navigator, so they run for one: qa for the first variant given,
imagery for the first with a world model (none: no imagery row).

JSON `cache`: {size: {stage: {variant: {B: {
  "cached": {"updates_per_s", "frames_per_s" (Stage.frames / update_s), "update_s", "compile_s",
  "compiled_before", "repeat_s", "cache_build_s", "cache_mb"},
  "uncached": {the same but the cache's two},
  "speedup": cached updates/s / uncached updates/s, "window" (bc's, else null)}}}}}.
JSON `cache_speedup`: {stage: speedup} for the first size, the first --cache-batches batch and the
stage's variant.
"""

from __future__ import annotations

import statistics
import time

from mindjax.train.agent import VARIANT_MODELS

from .common import Update

from _common import log

CACHED_STAGES = ("bc", "qa", "imagery")

NOTES = [
    "cache.<size>.<stage>.<variant>.<B>: the same update with the frozen inputs computed once "
    "(mindjax.train.cache) and rendered + encoded every update, repeats alternating; cache_speedup = "
    "cached / uncached updates/s for the stage's variant at the first --cache-batches batch, first size",
]


def variants_of(stage_name, variants) -> list[str]:
    """The variants a cache benchmark of a stage runs for: all for bc (it trains the navigator);
    for a stage without a navigator one: the first given, for imagery the first with a world model
    (none when no variant has one)."""
    if stage_name == "bc":
        return list(variants)
    return [v for v in variants if stage_name != "imagery" or "imagery" in VARIANT_MODELS[v]][:1]


def bench_cache(stage_name, variant, size, batch, ds, args):
    """The same update with the frozen-input cache and without, side by side: the repeats alternate
    (one of each, then again), so both see the same machine load. updates/s, frames/s, compile s,
    the cache's build time and size; `speedup` = cached updates/s / uncached updates/s."""
    updates = {"cached": Update(stage_name, variant, size, batch, ds, args.max_actions, cache=True),
               "uncached": Update(stage_name, variant, size, batch, ds, args.max_actions, cache=False)}
    first = {name: u.first_call() for name, u in updates.items()}
    times = {name: [] for name in updates}
    for _ in range(args.repeats):
        for name, u in updates.items():
            batches = [u.next_batch(i)[0] for i in range(args.steps)]
            t0 = time.perf_counter()
            u.run(batches)
            times[name].append((time.perf_counter() - t0) / args.steps)
    out = {}
    for name, u in updates.items():
        upd = statistics.median(times[name])
        out[name] = {"updates_per_s": 1.0 / upd, "frames_per_s": u.frames / upd, "update_s": upd,
                     "compile_s": first[name][0], "compiled_before": first[name][1], "repeat_s": times[name]}
    cached = updates["cached"]
    out["cached"]["cache_build_s"] = cached.cache_build_s
    out["cached"]["cache_mb"] = cached.data.cache.nbytes / 2**20
    out["speedup"] = out["cached"]["updates_per_s"] / out["uncached"]["updates_per_s"]
    out["window"] = getattr(cached.ctx.config, "window", None)
    return out


def run(args, ds, sizes, variants, stages, batches) -> tuple[dict, dict]:
    """(the JSON `cache`, the JSON `cache_speedup`; {} without batches)."""
    cache = {}
    for size in sizes:
        out = cache.setdefault(size, {})
        for stage_name in stages:
            for variant in variants_of(stage_name, variants):
                for b in batches:
                    t0 = time.perf_counter()
                    r = out.setdefault(stage_name, {}).setdefault(variant, {})[str(b)] = bench_cache(
                        stage_name, variant, size, b, ds, args)
                    log(f"{stage_name} {size} {variant} B={b}: cached {r['cached']['updates_per_s']:.1f} upd/s, "
                        f"uncached {r['uncached']['updates_per_s']:.1f} upd/s, speedup {r['speedup']:.1f}x "
                        f"(cache built in {r['cached']['cache_build_s']:.1f} s, {r['cached']['cache_mb']:.0f} MB) "
                        f"[{time.perf_counter() - t0:.0f} s]")
    speedup = {}
    if batches:
        size, b = sizes[0], str(batches[0])
        speedup = {st: cache[size][st][vs[0]][b]["speedup"]
                   for st in stages for vs in [variants_of(st, variants)] if vs}
    return cache, speedup
