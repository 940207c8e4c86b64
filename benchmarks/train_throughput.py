"""Training throughput: env frames/s of the a2c and bc updates, and the env's share of the a2c time.

    python benchmarks/train_throughput.py --json FILE [--data DIR] [--batches 16 64] [--repeats 3]
                                          [--steps 1] [--max-actions 50] [--sizes paper [small]]

Every update is built as the training loop builds it (`mindjax.train.loop.run_stage`):
`load_config(variant, size, overrides={"<stage>.batch_size": B, "a2c.max_actions": T})`,
`StageContext(Agent(cfg.agent), cfg.<stage>, CameraConfig(64, 64), path_length=...)`,
`jax.jit(make_update(stage, ctx)[0], donate_argnums=0)`, the state from `template_state`, the
frozen models fresh from `Agent.init(key, stage.needed(variant))` (fresh weights: the throughput
does not depend on what the weights learned, but the episode lengths do, see below), and the
batches from `StageData(ds, B, seed, target_fields=stage.rolls_out).batch_at(step)` (built before
the clock starts; their cost is `loader_s`). A stage that rolls out episodes reads its targets'
distance fields from the split's `mindjax.data.targets.TargetFields`, each solved once per split
and process (in training, by the loader the first time a batch holds its target), not inside
every update; here all of the split's are solved before the clock starts (`target_fields_s` and
`target_fields_mb` in the a2c JSON), so the updates timed are those of a run that has seen its
targets once (a later epoch, stage or seed of one experiment).

a2c: one update = a rollout of T = a2c.max_actions lockstep steps of B envs (every env is
stepped and rendered at every step; a finished episode stays frozen but is still computed) +
the gradient of the loss + Adam. env frames per update = B * T, so
`env_frames_per_s` = B * T / (median seconds per update). `active_share` = mean episode length /
T (from the update's `episode_length` metric): the share of those frames that belong to running
episodes (fresh weights stop early: the planner's stop has probability ~1/4).
bc: one update renders B * bc.window frames at the expert poses (no physics):
`env_frames_per_s` = B * window / (median seconds per update).

The env-only baseline, in the same process, at each batch: the same houses and spawns as the
a2c batch, `jax.vmap(env.step)` of the a2c stage's env (`mindjax.train.rl.env_for`) for T steps
with random forward / turn actions drawn up front (never stop, as in benchmarks/env_step.py:
physics + camera + geodesic reward per step), timed two ways: in one `lax.scan` ("scan", the
way the rollout runs it) and benchmarks/env_step.py's way, the compiled vmapped step called
once per step from Python ("per_call"). Both are timed before each timed update (interleaved,
so all three see the same machine load). `env_share` = median scan rollout / median a2c update,
`network_share` = 1 - env_share, `ratio_vs_env_only` = a2c env_frames_per_s / scan env-only
steps/s (equal to env_share by construction: both count B * T steps), `ratio_vs_env_step_py`
the same against the per-call steps/s; `goal_met` checks the goal (a2c at no less than a third
of env_step.py's env-only steps/s at the same batch) against the latter, `goal_met_vs_scan`
against the former.

Breakdown (at --breakdown-batches, default 16), measured in one interleaved loop: the env-only
scan, the a2c rollout alone (`stage.prepare`, jitted), for MIND the rollout with the planned
reward r_m switched off, and the update; so `measured_s` = {env_s, rollout_networks_s = rollout
- env (Agent.act + QA (+ r_m) inside the rollout), loss_grad_adam_s = update - rollout,
planned_reward_s = rollout - rollout without r_m}. Then one step's parts, each jitted alone at
batch B and called T times (unfused, one dispatch per call: estimates that need not add up to
the rollout): `env.step`, `Agent.act` (perception CNN, the navigator, and for MIND the VAE
encoder and the imagery LSTM+MDN step), the perception CNN and the VAE encoder alone,
`Agent.answer` (the QA model: the rollout calls it once, after the scan, for the final answer),
and for MIND the planned reward's `Agent.answer_with_mental_image` (VAE decode + perception CNN
on the mental image + QA; the rollout runs it after the scan at the planner steps only, batched:
`mindjax.train.episodes.planned_rewards`) and its VAE decode alone; `per_update_s` of a part =
T * its ms per step (for the last two, what calling them at every step would cost),
`share_of_update` divides that by the update time; `parts_in_rollout` are the parts the rollout
runs at every step.

`compile_s` is the first call's wall time (trace + compile + one run; with JAX's persistent
compilation cache, mindjax.cli.enable_compilation_cache, a rerun reads it from the cache). The
steady-state times are medians over --repeats repeats of --steps updates each, after that first
call. Without --data the tiny preset is generated (seed 0) into ~/.cache/mindjax/bench-data-tiny
(reused when it is there) or, failing that, a temporary folder.

The JSON (also printed to stdout): {"environment", "settings", "dataset", "env_only": {B: ...},
"a2c": {variant: {B: {"env_frames_per_s", "env_share", "network_share", "ratio_vs_env_only",
"ratio_vs_env_step_py", "goal_met", "compile_s", "update_s", ...}}}, "bc": {variant: {B: ...}},
"breakdown": {variant: {B: ...}}, "small": {"a2c", "bc", "breakdown"} (with --sizes ... small),
"cache": {size: {stage: {variant: {B: {"cached", "uncached", "speedup"}}}}}, "cache_speedup": {"bc", "qa",
"imagery"}, "stages": {size: {stage: {variant: {B: {path: {"updates_per_s", "frames_per_s", "compile_s",
"share", "parts_s", ...}}}}}}, "stages_markdown", "goal", "notes", "total_s"}.

Cached vs uncached (bc, qa, imagery at --cache-batches): the same stage config with `<stage>.cache`
on (its frozen inputs over the split built once, `mindjax.train.cache.build_cache`, timed as
`cache_build_s`) and off (render + frozen encoders inside every update), repeats alternating.

The per-stage page (every stage at --stage-batches, default 16 and 64; `stages` in the JSON,
`stages_markdown` a Markdown table of it, also written to --markdown FILE): for each stage, variant
(perception, vae, imagery and qa hold no navigator, so they run for the last --variants entry
only; vae and imagery for mind only), batch, and, where the stage has frozen inputs, the cached
and the uncached path: updates/s, frames/s (`Stage.frames`: frames the update reads, rendered or
from the cache), compile_s (first call), and `share` of the update's median time, from its parts
jitted alone and timed in one interleaved loop with it (`bench_stage_parts`):
  - render: the frames the update renders, rendered alone (0 on the cached path); for a2c and
    reinforce the env-only rollout of the same batch (physics + camera + reward);
  - frozen_models: `stage.prepare` minus render: the frozen encoders on the rendered frames (or
    the gathers from the cache); for a2c and reinforce the networks acting in the rollout
    (perception, navigator, for MIND the VAE encoder, imagery step and planned reward, the QA
    answer), forward only;
  - trained_models: the loss's value and gradient with respect to the trained models;
  - optimiser: global-norm clip + Adam + apply_updates;
  - other: the update minus prepare, gradient and optimiser: what fusing them in one program
    saves (negative) or costs, and after_update.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mindjax.cli import enable_compilation_cache
from mindjax.data.config import preset
from mindjax.data.spawns import SPAWN_LEVELS
from mindjax.data.storage import load_dataset
from mindjax.data.targets import target_fields
from mindjax.sim.camera import CameraConfig
from mindjax.sim.env import make_episode
from mindjax.actions import FORWARD, TURN_LEFT, TURN_RIGHT
from mindjax.train import rl
from mindjax.train.agent import Agent
from mindjax.train.config import load_config
from mindjax.train.episodes import sample_levels, spawn_episodes
from mindjax.train.cache import build_cache
from mindjax.train.agent import VARIANT_MODELS
from mindjax.train.loop import STAGE_DEFS, StageData, template_state
from mindjax.train.registry import FINETUNE_STAGES, PRETRAIN_STAGES
from mindjax.train.stage import StageContext, make_optimizer, make_update, render_poses

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import environment, median_seconds, write_json  # noqa: E402

RESOLUTION = 64
GOAL_RATIO = 1.0 / 3.0  # a2c env frames/s >= a third of env_step.py's steps/s at the same batch
CACHED_DATA = os.path.join(os.path.expanduser("~"), ".cache", "mindjax", "bench-data-tiny")


def log(msg):
    print(msg, file=sys.stderr, flush=True)


def block(tree):
    jax.block_until_ready(tree)
    return tree


def parse_ints(values, flag) -> list[int]:
    try:
        out = [int(v) for text in values for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise SystemExit(f"{flag}: expected positive integers, got {' '.join(map(str, values))!r}")
    if any(b <= 0 for b in out):
        raise SystemExit(f"{flag}: expected positive integers, got {' '.join(map(str, values))!r}")
    return sorted(set(out))


# ----------------------------------------------------------------------------- data

def dataset(path: str | None):
    """The dataset of --data, or the tiny preset (cached under ~/.cache/mindjax, generated once)."""
    if path:
        return load_dataset(path), path, False
    try:
        return load_dataset(CACHED_DATA), CACHED_DATA, False
    except Exception as e:
        stale = os.path.exists(CACHED_DATA)
        if stale:  # this benchmark's own copy, of an older format or damaged: made again
            log(f"note: {CACHED_DATA} cannot be used ({e}); generating it again")
    from mindjax.data.generate import generate

    t0 = time.perf_counter()
    log(f"no --data: generating the tiny preset into {CACHED_DATA} (one to two minutes)")
    try:
        os.makedirs(os.path.dirname(CACHED_DATA), exist_ok=True)
        generate(CACHED_DATA, preset("tiny"), seed=0, workers=2, progress=False, overwrite=stale)
        out = CACHED_DATA
    except (FileExistsError, OSError) as e:
        out = tempfile.mkdtemp(prefix="mindjax-bench-tiny-")
        log(f"note: cannot use {CACHED_DATA} ({e}); generating into {out}")
        generate(out, preset("tiny"), seed=0, workers=2, overwrite=True, progress=False)
    log(f"dataset generated in {time.perf_counter() - t0:.0f} s")
    return load_dataset(out), out, True


# ----------------------------------------------------------------------------- the updates

class Update:
    """One stage's jitted update for a variant, size and batch, as run_stage builds it."""

    def __init__(self, stage_name, variant, size, batch, ds, max_actions, seed=0, cache=False):
        overrides = {f"{stage_name}.batch_size": batch, "a2c.max_actions": max_actions,
                     "reinforce.max_actions": max_actions}
        if STAGE_DEFS[stage_name].frozen_frames is not None:
            overrides[f"{stage_name}.cache"] = cache
        self.cfg = cfg = load_config(variant, size=size, overrides=overrides, image_size=RESOLUTION)
        self.stage = stage = STAGE_DEFS[stage_name]
        self.agent = agent = Agent(cfg.agent)
        self.ctx = ctx = StageContext(agent, cfg.stage(stage_name), CameraConfig(RESOLUTION, RESOLUTION),
                                      path_length=int(ds.config.max_actions))
        key = jax.random.key(seed)
        self.state = template_state(stage, ctx, jax.random.fold_in(key, 1))
        self.frozen = agent.init(key, stage.needed(variant))
        update, _ = make_update(stage, ctx)
        self.fn = jax.jit(update, donate_argnums=0)
        self.data = StageData(ds, batch, seed, box_class=stage.needs_box_classes, target_fields=stage.rolls_out)
        # a stage that rolls out reads its targets' distance fields, each solved once per split and
        # process (in the loader, the first time a batch holds it): all solved here, before the clock
        self.fields = target_fields(ds[self.data.split_name]) if stage.rolls_out else None
        if self.fields is not None:
            self.fields.solve()
        self.frames = stage.frames(ctx)
        self.step = 0
        self.metrics = []
        self.cache_build_s = None
        if cache:  # the frozen inputs of the whole split, computed once (as run_stage does)
            t0 = time.perf_counter()
            self.data.cache = build_cache(stage, ctx, self.frozen, self.data)
            self.cache_build_s = time.perf_counter() - t0

    def params(self):
        return {**self.frozen, **self.state.params}

    def next_batch(self, ahead=0):
        """The batch of update `step + ahead` and the seconds it took to build."""
        t0 = time.perf_counter()
        b = block(self.data.batch_at(self.step + ahead))
        return b, time.perf_counter() - t0

    def run(self, batches):
        for b in batches:
            self.state, terms, m = self.fn(self.state, self.frozen, b)
            self.metrics.append(jax.device_get({**terms, **m}))  # the loop's sync point
            self.step += 1
        block(self.state)

    def first_call(self):
        b, _ = self.next_batch()
        t0 = time.perf_counter()
        self.run([b])
        return time.perf_counter() - t0


def timed_updates(u: Update, steps, repeats, baselines=None):
    """Seconds per update in each of `repeats` repeats of `steps` updates (batches built before
    the clock starts); `baselines` {name: callable}: each called once before each repeat and
    timed too (interleaved: the same machine load for all). Returns (update times, {name: times},
    loader times)."""
    baselines = baselines or {}
    upd, base, loader = [], {k: [] for k in baselines}, []
    for _ in range(repeats):
        for name, fn in baselines.items():
            t0 = time.perf_counter()
            fn()
            base[name].append(time.perf_counter() - t0)
        batches = []
        for i in range(steps):
            b, dt = u.next_batch(i)
            batches.append(b)
            loader.append(dt)
        t0 = time.perf_counter()
        u.run(batches)
        upd.append((time.perf_counter() - t0) / steps)
    return upd, base, loader


# ----------------------------------------------------------------------------- env only

def a2c_start(u: Update):
    """The env, the reset states and T random actions of an a2c update's batch (its first batch)."""
    env = rl.env_for(u.ctx)
    b = u.data.batch_at(0).questions
    key = jax.random.key(0)
    allowed = tuple(SPAWN_LEVELS.index(s) for s in u.ctx.config.spawn_levels)
    eps = spawn_episodes(b, sample_levels(key, b, allowed))
    ep = jax.jit(jax.vmap(make_episode))(eps.scene, eps.start_pose, eps.target_xy)
    B = eps.start_pose.shape[0]
    state = block(jax.jit(jax.vmap(env.reset))(jax.random.split(key, B), eps.scene, ep))
    T = env.config.max_actions
    rng = np.random.default_rng(0)
    acts = jnp.asarray(rng.choice([FORWARD, FORWARD, TURN_LEFT, TURN_RIGHT], size=(T, B)), jnp.int32)
    return env, state, block(acts)


class EnvOnly:
    """env.step of the a2c env, vmapped over the batch, T steps: in a lax.scan (one call), and
    called step by step from Python as benchmarks/env_step.py does."""

    def __init__(self, u: Update):
        self.env, self.state, self.acts = a2c_start(u)
        self.T, self.B = self.acts.shape
        step = jax.vmap(self.env.step)

        def rollout(state, acts):
            def body(s, a):
                s = step(s, a)
                return s, s.reward
            return jax.lax.scan(body, state, acts)  # the whole final state out: nothing is dead code

        t0 = time.perf_counter()
        self.scan = jax.jit(rollout)
        block(self.scan(self.state, self.acts))
        self.scan_compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        self.step = jax.jit(step)
        block(self.step(self.state, self.acts[0]))
        self.step_compile_s = time.perf_counter() - t0
        self.acts_list = block(list(self.acts))
        self.run_per_call()  # warm-up
        self.times = {"scan": [], "per_call": []}  # every timed rollout, over all the configs

    def run_scan(self):
        block(self.scan(self.state, self.acts))

    def run_per_call(self):
        s = self.state
        for a in self.acts_list:
            s = self.step(s, a)
        block(s)

    def baselines(self):
        """{name: callable} for timed_updates."""
        return {"scan": self.run_scan, "per_call": self.run_per_call}

    def record(self, times):
        for k, v in times.items():
            self.times[k].extend(v)

    def summary(self):
        n = self.B * self.T
        scan_s, call_s = statistics.median(self.times["scan"]), statistics.median(self.times["per_call"])
        return {
            "steps": self.T, "batch": self.B,
            "steps_per_s": n / scan_s, "rollout_s": scan_s, "ms_per_step": 1e3 * scan_s / self.T,
            "scan_compile_s": self.scan_compile_s, "repeat_s": self.times["scan"],
            "per_call": {"steps_per_s": n / call_s, "rollout_s": call_s,
                         "ms_per_step": 1e3 * call_s / self.T, "compile_s": self.step_compile_s,
                         "repeat_s": self.times["per_call"]},
        }


# ----------------------------------------------------------------------------- the measurements

def bench_a2c(variant, size, batch, ds, args, env_only: EnvOnly):
    u = Update("a2c", variant, size, batch, ds, args.max_actions)
    compile_s = u.first_call()
    u.metrics.clear()
    upd, base, loader = timed_updates(u, args.steps, args.repeats, env_only.baselines())
    env_only.record(base)
    T = u.ctx.config.max_actions
    update_s, env_s, call_s = statistics.median(upd), statistics.median(base["scan"]), statistics.median(base["per_call"])
    ep_len = float(np.mean([m["episode_length"] for m in u.metrics]))
    fps = u.frames / update_s
    r = {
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
    return r, u


def bench_bc(variant, size, batch, ds, args):
    u = Update("bc", variant, size, batch, ds, args.max_actions)
    compile_s = u.first_call()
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
        "frames_per_update": u.frames,
        "window": u.ctx.config.window,
        "loader_s": statistics.median(loader),
        "repeat_s": upd,
    }


def _one_variant(stage_name, variants):
    """The variant a cache benchmark of a stage without a navigator runs for: the first given, or
    for imagery the first with a world model (None: no variant has one)."""
    if stage_name != "imagery":
        return variants[0]
    return next((v for v in variants if "imagery" in VARIANT_MODELS[v]), None)


def bench_cache(stage_name, variant, size, batch, ds, args):
    """The same update with the frozen-input cache and without, side by side: the repeats alternate
    (one of each, then again), so both see the same machine load. updates/s, frames/s, compile s,
    the cache's build time and size; `speedup` = cached updates/s / uncached updates/s."""
    cached = Update(stage_name, variant, size, batch, ds, args.max_actions, cache=True)
    plain = Update(stage_name, variant, size, batch, ds, args.max_actions, cache=False)
    compile_s = {"cached": cached.first_call(), "uncached": plain.first_call()}
    times = {"cached": [], "uncached": []}
    for _ in range(args.repeats):
        for name, u in (("cached", cached), ("uncached", plain)):
            batches = [u.next_batch(i)[0] for i in range(args.steps)]
            t0 = time.perf_counter()
            u.run(batches)
            times[name].append((time.perf_counter() - t0) / args.steps)
    out = {}
    for name, u in (("cached", cached), ("uncached", plain)):
        upd = statistics.median(times[name])
        out[name] = {"updates_per_s": 1.0 / upd, "frames_per_s": u.frames / upd, "update_s": upd,
                     "compile_s": compile_s[name], "repeat_s": times[name]}
    out["cached"]["cache_build_s"] = cached.cache_build_s
    out["cached"]["cache_mb"] = cached.data.cache.nbytes / 2**20
    out["speedup"] = out["cached"]["updates_per_s"] / out["uncached"]["updates_per_s"]
    out["window"] = getattr(cached.ctx.config, "window", None)
    return out


def per_step_parts(u: Update, env_only: EnvOnly, repeats):
    """ms per call of each part of one rollout step, at the update's batch, each jitted alone
    (unfused, one dispatch per call: estimates, not a partition of the rollout). Repeats
    interleaved over the parts."""
    agent, params = u.agent, u.params()
    b = u.data.batch_at(0).questions
    rgb = env_only.state.obs.rgb
    q = block(jax.jit(agent.encode_question)(params, b.tokens, b.token_mask))
    carry = agent.initial_carry(rgb.shape[:1])
    key = jax.random.key(3)
    T = env_only.T
    carry1, out = jax.jit(agent.act)(params, key, carry, rgb, q)  # a carry with a frame in its buffer
    parts = {
        "env_step": (env_only.step, (env_only.state, env_only.acts[0])),
        "act": (jax.jit(agent.act), (params, key, carry, rgb, q)),
        "perception": (jax.jit(agent.features), (params, rgb)),
        "answer": (jax.jit(agent.answer), (params, carry1, b.tokens, b.token_mask)),
    }
    if agent.config.uses_mind:
        parts["vae_encode"] = (jax.jit(agent.code), (params, rgb))
        parts["planned_reward"] = (jax.jit(agent.answer_with_mental_image),
                                   (params, carry1.frames, carry1.frame_mask, out.imagined, b.tokens, b.token_mask))
        parts["vae_decode"] = (jax.jit(agent.mental_image), (params, out.imagined))
    runs = {}
    for name, (fn, a) in parts.items():
        block(fn(*a))

        def run(fn=fn, a=a):
            out = None
            for _ in range(T):
                out = fn(*a)
            block(out)

        runs[name] = run
    times = {k: [] for k in runs}
    for _ in range(repeats):
        for name, run in runs.items():
            t0 = time.perf_counter()
            run()
            times[name].append(time.perf_counter() - t0)
    return {k: 1e3 * statistics.median(v) / T for k, v in times.items()}


def bench_breakdown(u: Update, env_only: EnvOnly, args):
    """Where an a2c update's time goes, measured in one interleaved loop: the env-only rollout,
    the rollout alone (stage.prepare, jitted), for MIND the rollout without the planned reward
    r_m, and the update; then each part of a step, jitted alone."""
    ctx, stage = u.ctx, u.stage
    key = jax.random.key(5)

    def prepare_fn(c):
        return jax.jit(lambda params, batch, key, extra: stage.prepare(c, params, extra, batch, key))

    preps = {"rollout": prepare_fn(ctx)}
    if u.agent.config.uses_mind and ctx.config.rewards.use_planned:
        no_rm = dataclasses.replace(ctx.config, rewards=dataclasses.replace(ctx.config.rewards, use_planned=False))
        preps["rollout_without_r_m"] = prepare_fn(dataclasses.replace(ctx, config=no_rm))
    b, _ = u.next_batch()
    compile_s = {}
    for name, fn in preps.items():
        t0 = time.perf_counter()
        block(fn(u.params(), b, key, u.state.extra))
        compile_s[name] = time.perf_counter() - t0
    times = {k: [] for k in ("env_only", *preps, "update")}
    for i in range(args.repeats):  # interleaved: the same machine load for all
        b, _ = u.next_batch()
        t0 = time.perf_counter()
        env_only.run_scan()
        times["env_only"].append(time.perf_counter() - t0)
        params = u.params()  # the update donates the state: its current parameters each time
        for name, fn in preps.items():
            t0 = time.perf_counter()
            block(fn(params, b, jax.random.fold_in(key, i), u.state.extra))
            times[name].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        u.run([b])
        times["update"].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    upd = med["update"]
    measured = {
        "env_s": med["env_only"],
        "rollout_networks_s": med["rollout"] - med["env_only"],  # agent.act + QA (+ r_m) inside the rollout
        "loss_grad_adam_s": upd - med["rollout"],
    }
    if "rollout_without_r_m" in med:
        measured["planned_reward_s"] = med["rollout"] - med["rollout_without_r_m"]
    parts = per_step_parts(u, env_only, args.repeats)
    T = env_only.T
    out = {
        "update_s": upd,
        "rollout_s": med["rollout"],
        **({"rollout_without_r_m_s": med["rollout_without_r_m"]} if "rollout_without_r_m" in med else {}),
        "measured_s": measured,
        "measured_share_of_update": {k: v / upd for k, v in measured.items()},
        "rollout_share": med["rollout"] / upd,
        "compile_s": compile_s,
        "repeat_s": times,
        "per_step_ms": parts,
        "per_update_s": {k: T * v / 1e3 for k, v in parts.items()},
        "share_of_update": {k: T * v / 1e3 / upd for k, v in parts.items()},
        "parts_in_rollout": ["env_step", "act"],
    }
    out["parts_sum_s"] = sum(out["per_update_s"][k] for k in out["parts_in_rollout"])
    return out


RL_STAGES = FINETUNE_STAGES  # the stages that roll out episodes


def bench_stage_parts(stage_name, variant, size, batch, ds, args, cache, env_only=None):
    """One stage's update and its parts at one batch, the parts jitted alone and timed in one
    interleaved loop with the update: rendering (for a2c / reinforce the env-only rollout: physics +
    camera + reward), `stage.prepare` (rendering + the frozen models; for RL the rollout with the
    networks acting), the loss's value and gradient with respect to the trained models, and the
    optimiser (clip + Adam + apply). Shares of the update: render, frozen models (prepare -
    render; for RL the acting networks), trained models (loss + gradient), optimiser, and what is
    left (update - prepare - gradient - optimiser: fusion across the parts, after_update)."""
    u = Update(stage_name, variant, size, batch, ds, args.max_actions, cache=cache)
    compile_s = u.first_call()
    ctx, stage = u.ctx, u.stage
    key = jax.random.key(5)
    b, _ = u.next_batch()
    frozen = u.frozen
    prep = jax.jit(lambda params, batch, key, extra: stage.prepare(ctx, params, extra, batch, key))
    params = u.params()
    data = block(prep(params, b, key, u.state.extra))

    def value_grad(trained, data, extra, key):
        return jax.value_and_grad(lambda t: stage.loss(ctx, {**frozen, **t}, extra, data, key)[:2], has_aux=True)(trained)

    grad = jax.jit(value_grad)
    optimizer = make_optimizer(ctx.config)

    def opt_step(grads, opt_state, trained):
        updates, opt_state = optimizer.update(grads, opt_state, trained)
        return optax.apply_updates(trained, updates), opt_state

    opt = jax.jit(opt_step)
    grads = block(grad(u.state.params, data, u.state.extra, key)[1])
    if stage_name in RL_STAGES:
        render = env_only.run_scan
        rendered = env_only.B * env_only.T
    elif b.cache is not None:
        render, rendered = None, 0
    else:  # the frames the update renders: frames-per-update poses of the batch's questions
        k = u.frames // batch
        bb = b.questions
        poses = bb.poses[:, :k] if bb.poses.shape[1] >= k else jnp.resize(bb.poses, (batch, k, 3))
        rend = jax.jit(lambda scene, poses: render_poses(scene, poses, ctx.camera).rgb)
        block(rend(bb.scene, poses))
        render, rendered = (lambda: block(rend(bb.scene, poses))), batch * k
    runs = {
        "prepare": lambda: block(prep(u.params(), b, key, u.state.extra)),
        "grad": lambda: block(grad(u.state.params, data, u.state.extra, key)),
        "optimiser": lambda: block(opt(grads, u.state.opt_state, u.state.params)),
    }
    if render is not None:
        runs["render"] = render
    for fn in runs.values():
        fn()
    times = {k: [] for k in (*runs, "update")}
    for _ in range(args.repeats):  # interleaved: the same machine load for all
        for name, fn in runs.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
        bt = u.next_batch()[0]
        t0 = time.perf_counter()
        u.run([bt])
        times["update"].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    upd = med["update"]
    render_s = med.get("render", 0.0)
    parts = {"render_s": render_s, "frozen_models_s": med["prepare"] - render_s, "trained_models_s": med["grad"],
             "optimiser_s": med["optimiser"]}
    parts["other_s"] = upd - med["prepare"] - med["grad"] - med["optimiser"]
    return {
        "updates_per_s": 1.0 / upd,
        "frames_per_s": u.frames / upd,
        "update_s": upd,
        "compile_s": compile_s,
        "frames_per_update": u.frames,
        "frames_rendered_per_update": rendered,
        "parts_s": parts,
        "share": {k[:-2]: v / upd for k, v in parts.items()},
        "prepare_s": med["prepare"],
        "repeat_s": times,
        **({"cache_build_s": u.cache_build_s, "cache_mb": u.data.cache.nbytes / 2**20} if u.cache_build_s else {}),
    }


def stage_table(stages: dict) -> str:
    """The per-stage page as Markdown: one row per (size, stage, variant, batch, path)."""
    head = ("| size | stage | variant | batch | path | updates/s | frames/s | compile s | render | frozen | trained "
            "| optimiser | other |")
    rows = [head, "|---" * 13 + "|"]
    for size, per_stage in stages.items():
        for stage_name, per_variant in per_stage.items():
            for variant, per_b in per_variant.items():
                for b, paths in per_b.items():
                    for path, r in paths.items():
                        sh = r["share"]
                        rows.append(f"| {size} | {stage_name} | {variant} | {b} | {path} | {r['updates_per_s']:.2f} "
                                    f"| {r['frames_per_s']:.0f} | {r['compile_s']:.1f} | {sh['render']:.2f} "
                                    f"| {sh['frozen_models']:.2f} | {sh['trained_models']:.2f} "
                                    f"| {sh['optimiser']:.2f} | {sh['other']:.2f} |")
    return "\n".join(rows)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", default=None, help="write the JSON here (it is printed to stdout as well)")
    p.add_argument("--data", default=None, help="dataset folder (default: the tiny preset, generated once and cached)")
    p.add_argument("--batches", nargs="*", default=["16", "64"], help="a2c batch sizes (default 16 64; none to skip a2c)")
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
    p.add_argument("--cache-batches", nargs="+", default=["16", "64"],
                   help="batches of the cached vs uncached bc / qa / imagery updates (default 16 64)")
    p.add_argument("--no-cache", action="store_true", help="skip the cached vs uncached comparison")
    p.add_argument("--stage-batches", nargs="*", default=["16", "64"],
                   help="batches of the per-stage page: every stage's update and the shares of its parts "
                        "(default 16 64; none to skip)")
    p.add_argument("--stages", nargs="+", default=list(STAGE_DEFS), choices=list(STAGE_DEFS),
                   help="stages of the per-stage page (default: all)")
    p.add_argument("--markdown", default=None, help="write the per-stage page as a Markdown table here")
    args = p.parse_args(argv)
    if args.steps <= 0 or args.repeats <= 0 or args.max_actions <= 0:
        raise SystemExit("--steps, --repeats and --max-actions must be positive")
    batches = parse_ints(args.batches, "--batches")
    bc_batches = [] if args.no_bc else parse_ints(args.bc_batches or args.batches, "--bc-batches")
    breakdown = parse_ints(args.breakdown_batches, "--breakdown-batches") if args.breakdown_batches else []
    enable_compilation_cache()

    t_start = time.perf_counter()
    ds, data_path, generated = dataset(args.data)
    result = {
        "environment": environment(),
        "settings": {
            "resolution": f"{RESOLUTION}x{RESOLUTION}", "max_actions": args.max_actions, "batches": batches,
            "bc_batches": bc_batches, "breakdown_batches": breakdown, "variants": args.variants,
            "sizes": args.sizes, "steps": args.steps, "repeats": args.repeats,
            "compilation_cache": jax.config.jax_compilation_cache_dir,
        },
        "dataset": {"path": data_path, "preset": ds.config.preset, "generated_now": generated,
                    "train_questions": len(ds["train"]), "max_actions": int(ds.config.max_actions)},
        "env_only": {}, "a2c": {}, "bc": {}, "breakdown": {}, "cache": {},
    }
    env_only = {}
    for size in args.sizes:
        out = result if size == "paper" else result.setdefault(size, {"a2c": {}, "bc": {}, "breakdown": {}})
        for variant in args.variants:
            for b in batches:
                t0 = time.perf_counter()
                if b not in env_only:
                    env_only[b] = EnvOnly(Update("a2c", variant, size, b, ds, args.max_actions))
                r, u = bench_a2c(variant, size, b, ds, args, env_only[b])
                out["a2c"].setdefault(variant, {})[str(b)] = r
                log(f"a2c {size} {variant} B={b}: {r['env_frames_per_s']:.0f} env frames/s "
                    f"({r['update_s']:.2f} s/update), env-only {r['env_only_steps_per_s']:.0f} steps/s, "
                    f"env share {r['env_share']:.2f}, active {r['active_share']:.2f}, "
                    f"compile {r['compile_s']:.1f} s [{time.perf_counter() - t0:.0f} s]")
                if b in breakdown:
                    t0 = time.perf_counter()
                    d = out["breakdown"].setdefault(variant, {})[str(b)] = bench_breakdown(u, env_only[b], args)
                    log(f"  breakdown of {d['update_s']:.2f} s: rollout {d['rollout_s']:.2f} s; "
                        + ", ".join(f"{k} {v:.2f}" for k, v in d["measured_s"].items())
                        + "; per step ms " + ", ".join(f"{k} {v:.1f}" for k, v in d["per_step_ms"].items())
                        + f" [{time.perf_counter() - t0:.0f} s]")
                del u
            for b in bc_batches:
                t0 = time.perf_counter()
                r = out["bc"].setdefault(variant, {})[str(b)] = bench_bc(variant, size, b, ds, args)
                log(f"bc {size} {variant} B={b}: {r['env_frames_per_s']:.0f} frames/s ({r['update_s']:.2f} s/update), "
                    f"compile {r['compile_s']:.1f} s [{time.perf_counter() - t0:.0f} s]")

    cache_batches = [] if args.no_cache else parse_ints(args.cache_batches, "--cache-batches")
    for size in args.sizes:
        out = result["cache"].setdefault(size, {})
        for stage_name in ("bc", "qa", "imagery"):
            for variant in args.variants:
                if stage_name != "bc" and variant != _one_variant(stage_name, args.variants):
                    continue  # qa and imagery read no navigator: one variant is enough
                for b in cache_batches:
                    t0 = time.perf_counter()
                    r = out.setdefault(stage_name, {}).setdefault(variant, {})[str(b)] = bench_cache(
                        stage_name, variant, size, b, ds, args)
                    log(f"{stage_name} {size} {variant} B={b}: cached {r['cached']['updates_per_s']:.1f} upd/s, "
                        f"uncached {r['uncached']['updates_per_s']:.1f} upd/s, speedup {r['speedup']:.1f}x "
                        f"(cache built in {r['cached']['cache_build_s']:.1f} s, {r['cached']['cache_mb']:.0f} MB) "
                        f"[{time.perf_counter() - t0:.0f} s]")
    stage_batches = parse_ints(args.stage_batches, "--stage-batches") if args.stage_batches else []
    result["stages"] = {}
    for size in args.sizes:
        for stage_name in args.stages if stage_batches else []:
            stage = STAGE_DEFS[stage_name]
            for variant in args.variants:
                if stage_name in PRETRAIN_STAGES and variant != args.variants[-1]:
                    continue  # no navigator in these: one variant (the last, mind by default) is enough
                if set(STAGE_DEFS[stage_name].trains) - set(VARIANT_MODELS[variant]):
                    continue  # the variant has no such model (only MIND has a world model)
                for b in stage_batches:
                    paths = (True, False) if stage.frozen_frames is not None else (False,)
                    eo = None
                    if stage_name in RL_STAGES:
                        if b not in env_only:
                            env_only[b] = EnvOnly(Update("a2c", variant, size, b, ds, args.max_actions))
                        eo = env_only[b]
                    for cached in paths:
                        t0 = time.perf_counter()
                        path = ("cached" if cached else "uncached") if len(paths) == 2 else "update"
                        r = bench_stage_parts(stage_name, variant, size, b, ds, args, cached, eo)
                        result["stages"].setdefault(size, {}).setdefault(stage_name, {}).setdefault(
                            variant, {}).setdefault(str(b), {})[path] = r
                        log(f"{stage_name} {size} {variant} B={b} {path}: {r['updates_per_s']:.2f} upd/s, "
                            f"{r['frames_per_s']:.0f} frames/s, compile {r['compile_s']:.1f} s; shares "
                            + ", ".join(f"{k} {v:.2f}" for k, v in r["share"].items())
                            + f" [{time.perf_counter() - t0:.0f} s]")
    if result["stages"]:
        result["stages_markdown"] = stage_table(result["stages"])
        if args.markdown:
            with open(args.markdown, "w") as f:
                f.write(result["stages_markdown"] + "\n")
    if cache_batches:
        size, b = args.sizes[0], str(cache_batches[0])
        result["cache_speedup"] = {st: result["cache"][size][st][_one_variant(st, args.variants)][b]["speedup"]
                                   for st in ("bc", "qa", "imagery") if _one_variant(st, args.variants)}
    for b, e in env_only.items():
        result["env_only"][str(b)] = e.summary()
    goal = {}
    for key, out in [("paper", result)] + [(s, result[s]) for s in args.sizes if s != "paper"]:
        for variant, per_b in out["a2c"].items():
            for b, r in per_b.items():
                goal[f"{key}/{variant}/{b}"] = {"ratio_vs_env_step_py": r["ratio_vs_env_step_py"],
                                                "ratio_vs_env_only": r["ratio_vs_env_only"], "met": r["goal_met"]}
    result["goal"] = {"ratio": GOAL_RATIO, "against": "the env-only per-call rollout timed next to each update "
                      "(benchmarks/env_step.py's way; env_step_py_steps_per_s of each config)",
                      "per_config": goal, "all_met": bool(goal) and all(g["met"] for g in goal.values())}
    result["notes"] = [
        "a2c env frames per update = batch * max_actions: every env is stepped and rendered at each lockstep step, "
        "a finished episode stays frozen but is still computed; active_share = mean episode_length / max_actions",
        "fresh (untrained) weights: the throughput is that of trained ones, but episodes end early "
        "(the stop action is sampled), so active_share is low",
        "env_share = env-only rollout (lax.scan of vmapped env.step, same houses, batch and length) / a2c update, "
        "repeats interleaved; ratio_vs_env_only equals env_share by construction",
        "env-only per_call = benchmarks/env_step.py's way (compiled vmapped env.step called per step from Python), "
        "on the dataset's houses, timed next to each update; the goal is checked against it (goal_met), "
        "and against the scan (goal_met_vs_scan)",
        "breakdown.per_step_ms: each part jitted alone (unfused, one dispatch per call): estimates; "
        "breakdown.measured_s are differences of whole rollouts / updates timed in one interleaved loop",
        "compile_s = the first call's wall time (trace + compile + one run); with the persistent compilation cache "
        "a rerun reads the executable from it",
        "the machine may be shared: compare numbers of one run only (baselines are in the same process)",
        "cache.<size>.<stage>.<variant>.<B>: the same update with the frozen inputs computed once "
        "(mindjax.train.cache) and rendered + encoded every update, repeats alternating; cache_speedup = "
        "cached / uncached updates/s for the first variant at the first --cache-batches batch, first size",
    ]
    result["total_s"] = time.perf_counter() - t_start
    write_json(args.json, result)


if __name__ == "__main__":
    main()
