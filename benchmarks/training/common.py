"""What the training benchmarks share: a stage's update built as the training loop builds it, its
batches, and timing updates with baselines interleaved.

`Update(stage, variant, size, B, ds, T)` is one stage's update for an agent variant, size and
batch B, set up as `mindjax.train.loop.build_stage` sets it up, on the first device:
`load_config(variant, size, overrides={"<stage>.batch_size": B, "a2c.max_actions": T,
"reinforce.max_actions": T, "<stage>.cache": ...})`, `StageContext(Agent(cfg.agent),
cfg.<stage>, CameraConfig(64, 64), path_length=...)`, the program from the loop's own builder
(`jitted_update(stage, ctx, devices)`: for a2c and reinforce the rollout and the learning half
compiled apart, one program per stage and config in a process, so a config measured twice
compiles once), the state from `template_state`, the frozen models fresh from
`Agent.init(key, stage.needed(variant))` (fresh weights: the throughput does not depend on what
the weights learned, the episode lengths do), both replicated, and the batches from
`BatchSampler(ds, B, seed, ...).batch_at(step)`, sharded with `DataParallel.shard`, built before
the clock starts (their cost is `loader_s`). With `cache=True` the stage's frozen inputs over the
split are built once (`mindjax.train.cache.build_cache`, timed as `cache_build_s`). A stage that
rolls out episodes reads its targets' distance fields (`mindjax.data.targets.TargetFields`),
each solved once per split and process; all of the split's are solved before the clock starts,
so the updates timed are those of a run that has seen its targets once.
"""

from __future__ import annotations

import time

import jax

from mindjax.data.targets import target_fields
from mindjax.sim.camera import CameraConfig
from mindjax.train.agent import Agent
from mindjax.train.cache import build_cache
from mindjax.train.config import load_config
from mindjax.train.parallel import DataParallel
from mindjax.train.registry import STAGE_DEFS
from mindjax.train.stage import StageContext

# the training loop's own pieces, named in this one place
from mindjax.train.batches import BatchSampler
from mindjax.train.loop import INIT_STREAM
from mindjax.train.programs import jitted_update
from mindjax.train.restore import template_state

from _common import block, log

RESOLUTION = 64
RL_STAGES = tuple(name for name, s in STAGE_DEFS.items() if s.rolls_out)  # the stages that roll out episodes
_RUN = []  # the programs this process has called: an Update of a config met before reuses its program


class Update:
    """One stage's update for a variant, size and batch, with its state, frozen models and batches."""

    def __init__(self, stage_name, variant, size, batch, ds, max_actions, seed=0, cache=False):
        overrides = {f"{stage_name}.batch_size": batch, "a2c.max_actions": max_actions,
                     "reinforce.max_actions": max_actions}
        if STAGE_DEFS[stage_name].frozen_frames is not None:
            overrides[f"{stage_name}.cache"] = cache
        self.cfg = cfg = load_config(variant, size=size, overrides=overrides, image_size=RESOLUTION)
        self.stage = stage = STAGE_DEFS[stage_name]
        self.agent = agent = Agent(cfg.agent)
        scfg = cfg.stage(stage_name)
        self.ctx = ctx = StageContext(agent, scfg, CameraConfig(RESOLUTION, RESOLUTION),
                                      path_length=int(ds.config.max_actions))
        self.dp = dp = DataParallel(jax.devices()[:1])
        key = jax.random.key(seed)
        self.state = dp.replicate(template_state(stage, ctx, jax.random.fold_in(key, INIT_STREAM)))
        self.frozen = dp.replicate(agent.init(key, stage.needed(variant)))
        self.fn = jitted_update(stage, ctx, tuple(dp.mesh.devices.flat))
        self.data = BatchSampler(ds, batch, seed, box_class=stage.needs_box_classes, split=scfg.split,
                                 questions=scfg.questions, target_fields=stage.rolls_out,
                                 recovery=float(scfg.recovery_share) if scfg.split == "train" else 0.0)
        # solved before the clock: in training the loader solves each the first time a batch holds it
        self.fields = target_fields(ds[self.data.split_name]) if stage.rolls_out else None
        if self.fields is not None:
            self.fields.solve()
        self.frames = stage.frames(ctx)
        self.step = 0
        self.metrics = []
        self.cache_build_s = None
        if cache:
            t0 = time.perf_counter()
            self.data.cache = build_cache(stage, ctx, self.frozen, self.data)
            self.cache_build_s = time.perf_counter() - t0

    def params(self):
        return {**self.frozen, **self.state.params}

    def next_batch(self, ahead=0):
        """The batch of update `step + ahead`, on the device as the loop hands it over, and the
        seconds it took to build."""
        t0 = time.perf_counter()
        b = block(self.dp.shard(self.data.batch_at(self.step + ahead)))
        return b, time.perf_counter() - t0

    def run(self, batches):
        for b in batches:
            self.state, terms, m = self.fn(self.state, self.frozen, b)
            self.metrics.append(jax.device_get({**terms, **m}))  # the loop's sync point
            self.step += 1
        block(self.state)

    def first_call(self):
        """(seconds of the first update: trace + compile + one run, whether this process had
        compiled its programs already: then it is one run). A program JAX's persistent cache
        holds is read from it, not compiled."""
        programs = [p for p in (self.fn.program, self.fn.prepare) if p is not None]
        before = all(any(p is q for q in _RUN) for p in programs)
        _RUN.extend(p for p in programs if not any(p is q for q in _RUN))
        b, _ = self.next_batch()
        t0 = time.perf_counter()
        self.run([b])
        return time.perf_counter() - t0, before


def timed_updates(u: Update, steps, repeats, baselines=None):
    """Seconds per update in each of `repeats` repeats of `steps` updates (batches built before
    the clock starts); `baselines` {name: callable}: each called once before each repeat and
    timed too (interleaved: the same machine load for all). Returns (update times, {name: times},
    loader times)."""
    baselines = baselines or {}
    upd, base, loader = [], {k: [] for k in baselines}, []
    for _ in range(repeats):
        base_times = timed_calls(baselines)
        for k, t in base_times.items():
            base[k].append(t)
        batches = []
        for i in range(steps):
            b, dt = u.next_batch(i)
            batches.append(b)
            loader.append(dt)
        t0 = time.perf_counter()
        u.run(batches)
        upd.append((time.perf_counter() - t0) / steps)
    return upd, base, loader


def timed_calls(runs: dict) -> dict:
    """{name: seconds} of one call of each `runs` callable, in order."""
    out = {}
    for name, fn in runs.items():
        t0 = time.perf_counter()
        fn()
        out[name] = time.perf_counter() - t0
    return out



def each_config(sizes, variants, batches, measure, line) -> dict:
    """{size: {variant: {B: measure(variant, size, B)}}}, and after each a log line:
    `line(size, variant, B, entry)` and the seconds it took."""
    out = {}
    for size in sizes:
        for variant in variants:
            for b in batches:
                t0 = time.perf_counter()
                r = out.setdefault(size, {}).setdefault(variant, {})[str(b)] = measure(variant, size, b)
                log(f"{line(size, variant, b, r)} [{time.perf_counter() - t0:.0f} s]")
    return out
