"""Running a stage: run folder, data, frozen models, the jitted update in a Python loop,
checkpoints, resume, the NaN guard, progress and the summary.

    run_stage("vae", data="data/tiny", run="runs/r1", config=load_config("mind"), seed=0)

    with build_stage("vae", "data/tiny", "runs/r1", cfg) as built:   # the same, in parts
        state, terms, metrics = built.update(built.state, built.frozen, built.dp.shard(built.batches.batch_at(0)))
        entry = train_stage(built)                                    # the generic loop

The parts live beside it: the batches (`mindjax.train.batches`), what a run and its checkpoints
agree with and where frozen models come from (`mindjax.train.restore`), the compiled programs
(`mindjax.train.programs`). The loop reads of a stage config only what `StageConfig` declares
(the loop fields, the validation cadence and patience, the recovery share), so it names no stage.

- The batch of update s is a function of (seed, s) and the update's randomness of the state, so
  a run killed at any point and started again continues from its last checkpoint and ends with
  the same parameters, bit for bit (on one CPU).
- Every loss term of every update (the `terms` of Stage.loss, and their sum "loss") and the
  gradient norm are checked; a NaN or inf raises NonFiniteLossError (naming the step and the
  term) before anything is saved, so the last checkpoint stays the last good one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import sys
import threading
import time
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.data.storage import Dataset, load_dataset
from mindjax.sim.camera import CameraConfig
from mindjax.train.agent import Agent, AgentConfig
from mindjax.train.batches import BatchSampler
from mindjax.train.cache import build_cache
from mindjax.train.checkpoint import Checkpoints, TrainState, check_finite, config_to_dict, params_sha256
from mindjax.train.config import TrainConfig
from mindjax.train.parallel import DataParallel
from mindjax.train.programs import jitted_update, validation_score
from mindjax.train.registry import NAV_STAGES, STAGE_DEFS, STAGES
from mindjax.train.restore import (
    check_same_dataset, frozen_params, initial_params, run_config, stage_checkpoint_config, template_state,
)
from mindjax.train.runs import RunDir, write_json_atomic
from mindjax.train.stage import Stage, StageContext, Validation, make_optimizer
from mindjax.train.tracking import Callback, Trackers, open_trackers, parse_trackers

# the stream of the seed's key that initialises the trained models (the batches draw from their own)
INIT_STREAM = 1


def camera_for(agent_cfg: AgentConfig) -> CameraConfig:
    s = agent_cfg.image_size
    return CameraConfig(width=s, height=s)


@dataclasses.dataclass
class BuiltStage:
    """A stage ready to train (what `build_stage` returns, what `train_stage` runs): the initial
    state (resumed from the last checkpoint when there is one, `step0` updates done), the frozen
    parameters, the jitted update `(state, frozen, batch) -> (state, terms, metrics)` and the
    batches (`batches.batch_at(step)`, sharded with `dp.shard`). It holds the stage's checkpoint
    manager open: use it as a context manager (or close `checkpoints`)."""

    stage: Stage
    ctx: StageContext
    config: TrainConfig
    seed: int
    state: TrainState
    step0: int
    frozen: dict
    update: Callable
    batches: BatchSampler
    val_batches: Optional[BatchSampler]
    run: RunDir
    checkpoints: Checkpoints
    dp: DataParallel
    dataset: Dataset
    init_from: Optional[str]

    @property
    def validating(self) -> bool:
        return self.val_batches is not None

    def __enter__(self):
        return self

    def __exit__(self, *exc):  # (without `with`: built.close())
        self.close()

    def close(self) -> None:
        """Close the stage's checkpoint manager and release the run folder's lock."""
        try:
            self.checkpoints.close()
        finally:
            self.run.close()


# ----------------------------------------------------------------------------- setting up

def build_stage(stage_name: str, data: str | Dataset, run: str, config: TrainConfig, seed: int = 0,
                steps: Optional[int] = None, init_from: Optional[str] = None, devices=None,
                cache_dir: Optional[str] = None, quiet: bool = True, from_other_dataset: bool = False) -> BuiltStage:
    """Set up stage `stage_name` in run folder `run` (created, or checked against this config): its
    frozen models from the finished stages of the run (or of `init_from`), its initial state (from
    the stage it starts from, then resumed from its last checkpoint), its jitted update and its
    batches (with the frozen-input cache built, kept in files under `cache_dir` if given).
    `steps` overrides the stage config's budget. `init_from` must have been trained on the same
    dataset (its fingerprint) unless `from_other_dataset`."""
    if stage_name not in STAGE_DEFS:
        raise ValueError(f"unknown stage {stage_name!r}; stages: {list(STAGES)}")
    stage = STAGE_DEFS[stage_name]
    init_from = os.path.abspath(init_from) if init_from else None
    if init_from and not os.path.isfile(os.path.join(init_from, "config.json")):
        raise ValueError(f"--from {init_from!r}: not a run folder (no config.json)")
    if steps is not None:
        config = dataclasses.replace(config, **{stage_name: dataclasses.replace(config.stage(stage_name), steps=steps)})
    scfg = config.stage(stage_name)
    ds = data if isinstance(data, Dataset) else load_dataset(data)
    if init_from and not from_other_dataset:
        check_same_dataset(init_from, ds)
    rd = RunDir.open(run, run_config(config, ds))
    ck = None
    try:
        camera = camera_for(config.agent)
        ctx = StageContext(Agent(config.agent), scfg, camera, path_length=int(ds.config.max_actions))
        dp = DataParallel(devices)
        dp.check_batch_size(scfg.batch_size, f"{type(scfg).__name__}.batch_size")

        frozen = dp.replicate(frozen_params(stage, config, camera, rd.path, init_from))
        state = template_state(stage, ctx, jax.random.fold_in(jax.random.key(seed), INIT_STREAM))
        if stage.init_from:
            start = initial_params(stage, config, camera, rd.path, init_from)
            state = TrainState.create(start, make_optimizer(scfg), state.key, extra=state.extra)
        ck = Checkpoints(os.path.join(rd.checkpoint_dir, stage_name),
                         stage_checkpoint_config(config, stage_name, seed), max_to_keep=2, writer=True)
        state, step0 = ck.restore_latest(state, name=stage_name)
        step0 = int(step0 or 0)
        # the stage's resolved config, as this command runs it (the budget may grow between
        # commands), once its checkpoint has accepted it: a refused start leaves the run as it was
        write_json_atomic(os.path.join(rd.path, f"config-{stage_name}.json"),
                          {"stage": stage_name, "config": config_to_dict(scfg), "seed": int(seed), "init_from": init_from})
        rd.truncate_metrics(step0 if step0 else None, stage_name)
        state = dp.replicate(state)
        update = jitted_update(stage, ctx, tuple(dp.mesh.devices.flat))
        batches, val_batches = _samplers(stage, scfg, ds, seed, quiet)
        # a finished stage (its budget reached, or stopped early on val) runs no update: no cache to build
        finished = step0 >= scfg.steps or (val_batches is not None and bool(jax.device_get(state.extra.val.stopped)))
        if stage.frozen_frames is not None and scfg.cache and stage.needed(config.agent.variant) and not finished:
            for d in (batches, val_batches):
                if d is not None:
                    d.cache = build_cache(stage, ctx, frozen, d, progress=not quiet, directory=cache_dir)
    except BaseException:
        try:
            if ck is not None:
                ck.close()
        finally:
            rd.close()
        raise
    return BuiltStage(stage=stage, ctx=ctx, config=config, seed=int(seed), state=state, step0=step0, frozen=frozen,
                      update=update, batches=batches, val_batches=val_batches, run=rd, checkpoints=ck, dp=dp,
                      dataset=ds, init_from=init_from)


def _samplers(stage: Stage, scfg, ds: Dataset, seed: int, quiet: bool):
    """The batches trained on and, for a stage that validates, the val split's."""
    batches = BatchSampler(ds, scfg.batch_size, seed, box_class=stage.needs_box_classes, split=scfg.split,
                           questions=scfg.questions, target_fields=stage.rolls_out, progress=not quiet,
                           # recovery demonstrations are the train split's (the few-shot bc trains on val)
                           recovery=float(scfg.recovery_share) if scfg.split == "train" else 0.0)
    validates = stage.validate is not None and scfg.val_every > 0
    val_batches = (BatchSampler(ds, scfg.batch_size, seed, box_class=stage.needs_box_classes, split="val",
                                target_fields=stage.rolls_out, progress=not quiet) if validates else None)
    return batches, val_batches


# ----------------------------------------------------------------------------- training

def guard(terms: dict, metrics: dict, step: int) -> None:
    """NonFiniteLossError naming `step` and the term when a loss term (every entry of `terms`) is
    NaN or inf; then the same for the gradient norm: a finite loss with a non-finite gradient has
    just made the parameters NaN, and they must not be checkpointed as the last good state."""
    check_finite(terms, step)
    check_finite({"grad_norm": metrics["grad_norm"]}, step)


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped a stage at an update boundary, its checkpoint written: `stage`, `step` (the
    updates done, the checkpoint's step), `steps` (the budget), `checkpoint` (the folder)."""

    def __init__(self, stage: str, step: int, steps: int, checkpoint: str):
        self.stage, self.step, self.steps, self.checkpoint = stage, step, steps, checkpoint
        super().__init__(f"stage {stage!r} stopped at update {step} of {steps}, its checkpoint saved in {checkpoint}")


@contextlib.contextmanager
def _stop_at_update_boundary(quiet: bool):
    """While training: the first Ctrl-C (SIGINT) asks the loop to stop after the update running
    (`asked["stop"]`), so that it ends with a checkpoint and no save is cut short; a second one
    raises KeyboardInterrupt at once. Only the main thread can take signals: elsewhere Ctrl-C is
    Python's own."""
    asked = {"stop": False}
    if threading.current_thread() is not threading.main_thread():
        yield asked
        return

    def handler(signum, frame):
        if asked["stop"]:
            raise KeyboardInterrupt
        asked["stop"] = True
        if not quiet:
            print("\nmindjax: stopping after this update (Ctrl-C again to stop at once)", file=sys.stderr)

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield asked
    finally:
        signal.signal(signal.SIGINT, previous)


def train_stage(built: BuiltStage, quiet: bool = False, callbacks: Sequence[Callback] = ()) -> dict:
    """Run `built`'s updates from `step0` to its budget (or its early stop): guard every loss term,
    log, validate, checkpoint; then write and return the stage's summary entry. Each of `callbacks`
    is called as `fn(step, metrics)` at every logged step (Brax's `progress_fn`), with what
    metrics.jsonl gets as Python floats (mindjax.train.tracking's writers are such callbacks).
    Ctrl-C stops it after the update running, with a checkpoint of that step, raising
    TrainingInterrupted (the same call resumes from there, as after a kill)."""
    with _stop_at_update_boundary(quiet) as asked:
        return _train_loop(built, quiet, callbacks, asked)


def _train_loop(built: BuiltStage, quiet: bool, callbacks: Sequence[Callback], asked: dict) -> dict:
    b, stage, scfg, rd = built, built.stage, built.ctx.config, built.run
    state = b.state
    stopped = b.validating and bool(jax.device_get(state.extra.val.stopped))
    bar = _progress(scfg.steps, b.step0, stage.name, quiet)
    meter = _Throughput(stage.frames(b.ctx))
    last, t_start = {}, time.monotonic()
    for step in range(b.step0, scfg.steps if not stopped else b.step0):
        # UPDATE
        state, terms, metrics = b.update(state, b.frozen, b.dp.shard(b.batches.batch_at(step)))
        terms, metrics = jax.device_get((terms, metrics))
        guard(terms, metrics, step + 1)
        metrics, done = {**terms, **metrics}, step + 1
        meter.tick()
        # VALIDATE: keep the best parameters on val, stop once they stop improving
        if b.validating and (done % scfg.val_every == 0 or done == scfg.steps):
            state, val = _validation_check(stage, b.ctx, scfg, state, b.frozen, b.val_batches, done)
            metrics = {**metrics, **val}
            stopped = bool(val["val_stopped"])
        last = metrics
        finish = done == scfg.steps or stopped
        if b.validating and finish:  # the stage's result: its best parameters on val
            state = state.replace(params=state.extra.val.params)
        # LOG, CHECKPOINT
        if done % scfg.log_every == 0 or finish:
            logged = {**metrics, **meter.read()}
            rd.log(done, logged, stage.name)
            if callbacks:
                scalars = {k: float(v) for k, v in logged.items() if np.ndim(v) == 0}
                for fn in callbacks:
                    fn(done, scalars)
            if bar is not None:
                bar.set_postfix({stage.key_metric: f"{float(metrics[stage.key_metric]):.4g}"}, refresh=False)
        if done % scfg.checkpoint_every == 0 or finish or asked["stop"]:
            b.checkpoints.save(state, step=done)
        if bar is not None:
            bar.update(1)
        if stopped:
            break
        if asked["stop"] and not finish:
            if bar is not None:
                bar.close()
            b.state = state
            raise TrainingInterrupted(stage.name, done, scfg.steps, b.checkpoints.directory)
    if bar is not None:
        bar.close()
    b.state = state
    return _write_summary(b, last, time.monotonic() - t_start)


def run_stage(stage_name: str, data: str | Dataset, run: str, config: TrainConfig, seed: int = 0,
              steps: Optional[int] = None, quiet: bool = False, init_from: Optional[str] = None,
              devices=None, cache_dir: Optional[str] = None, log: str | Sequence[str] = "jsonl",
              callbacks: Sequence[Callback] = (), from_other_dataset: bool = False) -> dict:
    """Train one stage to `steps` updates (default: the stage config's), resuming the run's
    checkpoint of that stage when there is one: `build_stage`, then `train_stage`. Returns the
    stage's summary entry. `cache_dir`: keep the stage's frozen-input cache in files there
    (mindjax.train.cache), not only in memory. `log`: the metric writers beside metrics.jsonl
    (mindjax.train.tracking: "tensorboard", "wandb"); with one, a navigation stage that finishes
    also logs one test episode's pictures (mental images, GIF, top-down paths). `callbacks`: more
    `fn(step, metrics)` for train_stage. `from_other_dataset`: as in build_stage."""
    names = parse_trackers(log)  # refused before anything is built or written
    with build_stage(stage_name, data, run, config, seed=seed, steps=steps, init_from=init_from, devices=devices,
                     cache_dir=cache_dir, quiet=quiet, from_other_dataset=from_other_dataset) as built:
        with open_trackers(names, built.run.path, stage_name, built.step0, config_to_dict(config)) as track:
            entry = train_stage(built, quiet=quiet, callbacks=[track, *callbacks] if track.active else callbacks)
            if track.active and stage_name in NAV_STAGES:
                log_episode_pictures(track, built.run.path, stage_name, entry["final_step"])
            return entry


def log_episode_pictures(track: Trackers, run: str, nav_stage: str, step: int, question: Optional[int] = None,
                         out_dir: Optional[str] = None, max_actions: Optional[int] = None) -> dict:
    """The pictures of `viz episode` for a test question (default: the first with a T-10 spawn) of
    the run's agent with the navigator of `nav_stage`, written to `out_dir` (default
    RUN/pictures/<nav_stage>/) and sent to `track`: PNGs as images, the episode as an animated GIF.
    Returns episode_pictures' result."""
    import imageio.v3 as iio

    from mindjax.eval.evaluate import EVAL_MAX_ACTIONS, load_agent
    from mindjax.eval.pictures import episode_pictures

    if question is None:
        valid = np.flatnonzero(load_dataset(load_agent(run, nav_stage)[2]["data"])["test"].questions["spawn_valid"][:, 0])
        if not len(valid):
            raise ValueError(f"{run!r}: its dataset's test split has no question with a T-10 spawn to draw")
        question = int(valid[0])
    res = episode_pictures(run, question, out_dir or os.path.join(run, "pictures", nav_stage), nav_stage=nav_stage,
                           max_actions=max_actions or EVAL_MAX_ACTIONS)
    for name, path in sorted(res["files"].items()):
        if path.endswith(".gif"):
            track.gif(name, path, step)
        else:
            track.image(name, iio.imread(path), step)
    return res


# ----------------------------------------------------------------------------- the loop's parts

def _validation_check(stage: Stage, ctx: StageContext, scfg, state: TrainState, frozen, val_batches, done: int):
    """Score the current parameters on val; keep them as the best when they beat it, count a stale
    check otherwise, and stop once `patience` checks in a row have not improved."""
    rec = state.extra.val
    score = validation_score(stage, ctx, state.params, frozen, state.extra, val_batches)
    better = score > float(rec.best)
    stale = 0 if better else int(rec.stale) + 1
    stop = scfg.patience > 0 and stale >= scfg.patience
    new = Validation(best=jnp.float32(score if better else rec.best), best_step=jnp.int32(done if better else rec.best_step),
                     stale=jnp.int32(stale), stopped=jnp.bool_(stop),
                     params=jax.tree.map(jnp.copy, state.params) if better else rec.params)
    # on the devices and in the layout of the record it replaces: the next update must not recompile
    new = jax.tree.map(lambda x, old: jax.device_put(jnp.asarray(x, old.dtype), old.sharding), new, rec)
    state = state.replace(extra=state.extra._replace(val=new))
    return state, {f"val_{stage.validate}": score, "val_best": float(new.best), "val_stopped": float(stop)}


class _Throughput:
    """Frames and updates per second since the last logged step."""

    def __init__(self, frames_per_update: int):
        self.frames_per_update, self.t, self.n = frames_per_update, time.monotonic(), 0

    def tick(self):
        self.n += 1

    def read(self) -> dict:
        dt = max(time.monotonic() - self.t, 1e-9)
        out = {"frames_per_s": self.frames_per_update * self.n / dt, "updates_per_s": self.n / dt}
        self.t, self.n = time.monotonic(), 0
        return out


def _write_summary(b: BuiltStage, last: dict, wall_time_s: float) -> dict:
    """The stage's summary entry, from the last update's metrics (`last`; empty when no update ran)."""
    stage, rd, state = b.stage, b.run, b.state
    if not last:  # no update ran: the stage had finished (its budget reached, or stopped early)
        done_before = rd.read_summary().get(stage.name)
        if done_before is not None and done_before.get("params_sha256") == params_sha256(jax.device_get(state.params)):
            return done_before  # its summary stays as the run that trained it wrote it
        last = {k: v for k, v in (rd.read_metrics(stage.name) or [{}])[-1].items()
                if k not in ("step", "stage", "frames_per_s", "updates_per_s")}  # as a run that ends here
    final = {k: v for k, v in last.items() if np.ndim(v) == 0}
    extra = {k: final[k] for k in stage.summary if k in final}
    final_step = b.ctx.config.steps
    if b.validating:
        v = jax.device_get(state.extra.val)
        final_step = int(jax.device_get(state.step))
        extra.update(val_best=float(v.best), val_best_step=int(v.best_step), stopped_early=bool(v.stopped))
    return rd.write_summary(stage.name, final_step, final, jax.device_get(state.params),
                            wall_time_s=wall_time_s, seed=b.seed, devices=b.dp.size, init_from=b.init_from,
                            data=os.path.abspath(b.dataset.path), variant=b.config.agent.variant, **extra)


def _progress(total, initial, desc, quiet):
    if quiet:
        return None
    from tqdm.auto import tqdm
    return tqdm(total=total, initial=initial, desc=desc, unit="upd", dynamic_ncols=True, file=sys.stderr)


__all__ = ["run_stage", "build_stage", "train_stage", "log_episode_pictures", "BuiltStage", "TrainingInterrupted",
           "camera_for", "guard"]
