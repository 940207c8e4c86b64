"""Running a stage: run folder, data, frozen models, the jitted update in a Python loop,
checkpoints, resume, the NaN guard, progress and the summary.

    run_stage("vae", data="data/tiny", run="runs/r1", config=load_config("mind"), seed=0)

    with build_stage("vae", "data/tiny", "runs/r1", cfg) as built:   # the same, in parts
        state, terms, metrics = built.update(built.state, built.frozen, built.dp.shard(built.batches.batch_at(0)))
        entry = train_stage(built)                                    # the generic loop

- The run folder (`mindjax.train.runs.RunDir`) holds config.json = the agent config and the
  dataset's fingerprint; a folder written for another agent or dataset is refused, naming the
  field. Each stage checkpoints into `checkpoints/<stage>/` with its own config (the agent, the
  stage's fields but its step budget and logging cadence, the seed); a resume under a different
  stage config is refused the same way.
- Frozen models come from the finished stages of this run, or of `init_from` (another run
  folder, e.g. a shared pretraining run); their configs are checked model by model.
- The batch of update s is a function of (seed, s) and the update's randomness of the state, so
  a run killed at any point and started again continues from its last checkpoint and ends with
  the same parameters, bit for bit (on one CPU).
- Every loss term of every update (the `terms` of Stage.loss, and their sum "loss") and the
  gradient norm are checked; a NaN or inf raises NonFiniteLossError (naming the step and the
  term) before anything is saved, so the last checkpoint stays the last good one.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import sys
import time
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.data.loader import Loader
from mindjax.data.storage import MANIFEST, Dataset, load_dataset, recovery_rows
from mindjax.models.perception import box_classes
from mindjax.scenes.generator import generate_house
from mindjax.sim.camera import CameraConfig
from mindjax.train.agent import Agent, AgentConfig
from mindjax.train.cache import build_cache
from mindjax.train.checkpoint import (
    Checkpoints, CheckpointConfigError, TrainState, check_finite, config_to_dict, params_sha256,
)
from mindjax.train.config import TrainConfig
from mindjax.train.parallel import DataParallel
from mindjax.train.registry import PRODUCERS, STAGE_DEFS, STAGES
from mindjax.train.runs import RunDir, write_json_atomic
from mindjax.train.stage import (
    OPTIMIZER_FIELDS, Stage, StageBatch, StageContext, Validation, make_learn, make_optimizer, make_prepare,
    make_update,
)
# sub-configs a model's parameters were trained against besides its own, checked when they are
# loaded: the imagery model reads and predicts the codes of the VAE its stage had frozen
CONFIG_READS = {"imagery": ("vae",)}
# fields of a stage config that do not change what a checkpoint holds
_CADENCE = ("steps", "log_every", "checkpoint_every", "cache")


class StageOrderError(RuntimeError):
    """A stage needs parameters of a stage that has not finished (in this run or --from)."""


def dataset_fingerprint(ds: Dataset) -> str:
    with open(os.path.join(ds.path, MANIFEST), "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def run_config(cfg: TrainConfig, ds: Dataset) -> dict:
    return {"agent": config_to_dict(cfg.agent), "dataset": {"fingerprint": dataset_fingerprint(ds),
                                                             "preset": ds.config.preset}}


def stage_checkpoint_config(cfg: TrainConfig, stage: str, seed: int) -> dict:
    """What a stage's checkpoints must agree on to be resumed: the agent, the stage's fields
    except its logging cadence and its step budget (which may grow between commands, unless a
    decaying learning rate reads it: its schedule would change under the updates already done),
    and the seed (not --from: the frozen models it supplies are checked when they are loaded)."""
    scfg = cfg.stage(stage)
    s = config_to_dict(scfg)
    for f in _CADENCE:
        if not (f == "steps" and scfg.schedule_reads_steps):
            s.pop(f, None)
    return {"agent": config_to_dict(cfg.agent), "stage": s, "seed": int(seed)}


def camera_for(agent_cfg: AgentConfig) -> CameraConfig:
    s = agent_cfg.image_size
    return CameraConfig(width=s, height=s)


# ----------------------------------------------------------------------------- data

class StageData:
    """The train split as fixed-shape batches; the batch of update `step` depends only on
    (seed, step): epoch e = step // len(self) is a permutation drawn from fold_in(key, e)."""

    def __init__(self, ds: Dataset, batch_size: int, seed: int, box_class: bool = False, split: str = "train",
                 questions: int = 0, target_fields: bool = False, progress: bool = False, recovery: float = 0.0):
        """`questions` > 0: a seeded subset of that many of the split's questions. `recovery` > 0:
        their recovery demonstrations (rows of their own, `mindjax.data.storage`: behaviour
        cloning's) make up that share of every epoch's rows. An epoch then holds as many rows as
        the questions and their recovery demonstrations together, round(recovery x that) of them
        recovery demonstrations and the rest questions, each drawn afresh per epoch from its pool as
        a run of permutations (every row once before any row twice): with one demonstration per
        question, 0.5 is about every row once. `loader.indices` holds every row an epoch can draw."""
        self.loader = Loader(ds, split, batch_size, target_fields=target_fields, progress=progress)
        self.split_name, self.dataset_fingerprint = split, dataset_fingerprint(ds)
        self.cache = None  # a FrozenCache (mindjax.train.cache): its rows are handed out as batch.cache
        if questions:
            if questions > len(self.loader.indices):
                raise ValueError(f"questions: the {split!r} split has {len(self.loader.indices)} questions, "
                                 f"fewer than the {questions} asked for")
            subset = np.random.default_rng(12345).permutation(self.loader.indices)[:questions]
            self.loader.indices = np.sort(subset).astype(np.int32)
        if not 0 <= recovery < 1:
            raise ValueError(f"recovery: the share of an epoch's rows that are recovery demonstrations must lie "
                             f"in [0, 1) (got {recovery!r})")
        self.questions = self.loader.indices
        self.recovery, self.recovery_per_epoch = np.zeros(0, np.int32), 0
        self.epoch_size = len(self.questions)
        if recovery > 0:
            self.recovery = recovery_rows(self.loader.split.questions["recovers"], self.questions).astype(np.int32)
            if len(self.recovery) == 0:
                raise ValueError(f"recovery: the {split!r} split holds no recovery demonstrations of its questions "
                                 f"(a dataset written with DataConfig.recovery_demos = 0?): train with a share of 0 "
                                 f"(bc.recovery_share)")
            self.epoch_size = len(self.questions) + len(self.recovery)
            self.recovery_per_epoch = int(round(recovery * self.epoch_size))
            self.loader.indices = np.sort(np.r_[self.questions, self.recovery]).astype(np.int32)
        self.key = jax.random.fold_in(jax.random.key(seed), 7)
        self._order = (None, None)
        self.box_class = None
        if box_class:
            sp = ds[split]
            mb = sp.scenes["box_center"].shape[1]
            hc = ds.config.house_config
            self.box_class = np.stack([box_classes(generate_house(int(s), hc), mb) for s in sp.house_seed])
            self.house = sp.questions["house"]

    def __len__(self) -> int:
        """Batches per epoch."""
        return -(-self.epoch_size // self.loader.batch_size)

    def epoch_rows(self, epoch: int) -> np.ndarray:
        """Epoch `epoch`'s rows in order: `epoch_size` rows, `recovery_per_epoch` of them recovery
        demonstrations and the rest questions (all of them without recovery), permuted."""
        k = jax.random.fold_in(self.key, epoch)
        rows = self.questions
        if len(self.recovery):
            n_rec = self.recovery_per_epoch
            rows = np.r_[_draw(self.questions, self.epoch_size - n_rec, jax.random.fold_in(k, 1)),
                         _draw(self.recovery, n_rec, jax.random.fold_in(k, 2))]
        return rows[np.asarray(jax.random.permutation(k, len(rows)))]

    def rows_at(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """The rows of update `step`'s batch and which are real (the epoch's last batch is padded)."""
        epoch, i = divmod(int(step), len(self))
        if self._order[0] != epoch:
            self._order = (epoch, self.epoch_rows(epoch))
        order, b = self._order[1], self.loader.batch_size
        idx = order[i * b:(i + 1) * b]
        valid = np.ones(len(idx), bool)
        if len(idx) < b:
            valid = np.r_[valid, np.zeros(b - len(idx), bool)]
            idx = np.r_[idx, np.resize(order, b - len(idx))]
        return idx, valid

    def batch_at(self, step: int) -> StageBatch:
        idx, valid = self.rows_at(step)
        return StageBatch(questions=self.loader.batch(idx, valid),
                          cache=None if self.cache is None else self.cache.gather(idx),
                          box_class=None if self.box_class is None else jnp.asarray(self.box_class[self.house[idx]]))


def _draw(pool: np.ndarray, n: int, key) -> np.ndarray:
    """n rows of `pool` (sorted): the first n of a run of its permutations, so every row once
    before any twice; all of it, in order, when n is its size."""
    if n == len(pool):
        return pool
    if n == 0:
        return pool[:0]
    reps = -(-n // len(pool))
    perms = [np.asarray(jax.random.permutation(jax.random.fold_in(key, r), len(pool))) for r in range(reps)]
    return np.sort(pool[np.concatenate(perms)[:n]])


# ----------------------------------------------------------------------------- parameters

def _validates(stage: Stage, scfg) -> bool:
    return stage.validate is not None and getattr(scfg, "val_every", 0) > 0


def template_state(stage: Stage, ctx: StageContext, key) -> TrainState:
    """A fresh state of `stage`: its models initialised from `key`, its Extra from `init_extra`."""
    params = ctx.agent.init(key, stage.trains)
    return TrainState.create(params, make_optimizer(ctx.config), key, extra=stage.init_extra(ctx, params))


def abstract_state(stage: Stage, ctx: StageContext) -> TrainState:
    """What a checkpoint of `stage` is restored into: the shapes and dtypes of `template_state`
    (jax.ShapeDtypeStruct leaves; the key a real one), so that no parameter is drawn and no
    initialisation compiled just to be overwritten."""
    key = jax.random.key(0)
    return jax.eval_shape(lambda k: template_state(stage, ctx, k), key).replace(key=key)


def _finished(run_path: str, stage: str) -> bool:
    if not os.path.isfile(os.path.join(run_path, "summary.json")):
        return False
    return stage in RunDir(run_path, {}, True).read_summary()


def run_roots(run_paths: list[str]) -> list[str]:
    """The run folders in `run_paths` followed by those their stages took models from (--from),
    transitively, in order and without repeats."""
    out, todo = [], [os.path.abspath(p) for p in run_paths if p]
    while todo:
        p = todo.pop(0)
        if p in out:
            continue
        out.append(p)
        if os.path.isfile(os.path.join(p, "summary.json")):
            todo += [e["init_from"] for e in RunDir(p, {}, True).read_summary().values() if e.get("init_from")]
    return out


def load_stage_params(run_paths: list[str], stage: str, cfg: TrainConfig, camera: CameraConfig, models) -> dict:
    """The final parameters of `models` trained by `stage`, from the first run folder in
    `run_paths` (or a run they took models from) where that stage has finished; configs are
    compared model by model."""
    for path in run_roots(run_paths):
        if not path or not _finished(path, stage):
            continue
        st = STAGE_DEFS[stage]
        ck = Checkpoints(os.path.join(path, "checkpoints", stage), {"agent": config_to_dict(cfg.agent)})
        try:
            step = ck.latest_step()
            if step is None:
                continue
            # the state's structure is the one the stage was trained with: its optimizer's as saved
            saved = ck.saved_config(step).get("stage", {})
            scfg = dataclasses.replace(cfg.stage(stage), **{f: saved[f] for f in OPTIMIZER_FIELDS if f in saved})
            template = abstract_state(st, StageContext(Agent(cfg.agent), scfg, camera))
            state = ck.restore(template, step, only=tuple(f"agent.{x}" for m in models
                                                          for x in (m,) + CONFIG_READS.get(m, ())))
        finally:
            ck.close()
        return {m: state.params[m] for m in models}
    return {}


def frozen_params(stage: Stage, cfg: TrainConfig, camera, run_path: str, init_from: Optional[str]) -> dict:
    paths = [run_path] + ([os.path.abspath(init_from)] if init_from else [])
    out = {}
    for m in stage.needed(cfg.agent.variant):
        got = {}
        for producer in PRODUCERS[m]:
            got = load_stage_params(paths, producer, cfg, camera, (m,))
            if got:
                break
        if not got:
            where = " or ".join(repr(p) for p in paths)
            raise StageOrderError(f"stage {stage.name!r} needs the {m!r} parameters of a finished "
                                  f"{' / '.join(PRODUCERS[m])} stage in {where}: run "
                                  f"`mindjax train {PRODUCERS[m][-1]}` there first (or pass --from RUN_DIR)")
        out.update(got)
    return out


# ----------------------------------------------------------------------------- the loop

# the stage-config fields only this loop reads (how long, how often, which questions): the update of
# a stage must not depend on them, so that runs that differ only there (the budgets, the few-shot
# sizes and splits) share one compiled update. Not `cache` nor `val_every`: they change what the
# update is handed (cached rows in the batch, the early-stopping record in the state), so each
# setting is a program of its own
LOOP_FIELDS = ("steps", "log_every", "checkpoint_every", "split", "questions", "patience")


def update_context(ctx: StageContext) -> StageContext:
    """`ctx` with the loop's fields of its stage config at their defaults: the key of the update
    (but `steps` under a decaying learning rate, whose schedule it sets)."""
    cfg = ctx.config
    loop = tuple(f for f in LOOP_FIELDS if not (f == "steps" and cfg.schedule_reads_steps))
    defaults = {f.name: f.default for f in dataclasses.fields(cfg) if f.name in loop}
    return dataclasses.replace(ctx, config=dataclasses.replace(cfg, **defaults))


@dataclasses.dataclass(frozen=True, eq=False)
class Update:
    """A stage's jitted update, called as `update(state, frozen, batch) -> (state, terms,
    metrics)`: `program` (jitted) takes the config's program inputs (`StageConfig.program_inputs`:
    the RL reward switches) as a fourth argument, `inputs` here, so that configs differing only
    there share its compilation. For a stage with a `prepare_config`, `prepare` is its prepare
    compiled apart (shared by the stages and configs it serves) and `program` the loss half, which
    learns from prepare's data."""

    program: Callable
    inputs: Optional[dict]
    prepare: Optional[Callable] = None

    def __call__(self, state, frozen, batch):
        if self.prepare is not None:
            batch = self.prepare(state.params, None, state.key, state.step, frozen, batch, self.inputs)
        return self.program(state, frozen, batch, self.inputs)


def jitted_update(stage: Stage, ctx: StageContext, devices: tuple) -> Update:
    """The update of `stage` in `ctx` on `devices`: one per stage, context (up to its LOOP_FIELDS)
    and devices in a process, and one compiled program per context up to its program inputs too,
    so that runs of the same stage and config (seeds, experiments, budgets, the reward ablation)
    reuse its compilation."""
    return _update(stage, update_context(ctx), devices)


@functools.lru_cache(maxsize=32)
def _update(stage: Stage, ctx: StageContext, devices: tuple) -> Update:
    inputs = ctx.config.program_inputs()
    inputs = DataParallel(list(devices)).replicate(inputs) if inputs else None
    keyed = dataclasses.replace(ctx, config=ctx.config.program_key())
    # On a mesh of several devices the whole update stays one program: the rollout compiled apart
    # hung now and then on a 4-device CPU mesh (its devices waiting at two different collectives),
    # which the whole update has not done (tests/test_train_parallel.py compares the two)
    if stage.prepare_config is None or len(devices) > 1:
        return Update(_jitted_update(stage, keyed, devices), inputs)
    prepare_ctx = dataclasses.replace(keyed, config=stage.prepare_config(keyed.config))
    return Update(_jitted_learn(stage, keyed, devices), inputs, _jitted_prepare(stage.prepare, prepare_ctx, devices))


@functools.lru_cache(maxsize=32)
def _jitted_prepare(prepare: Callable, ctx: StageContext, devices: tuple):
    # keyed by the prepare function and the config it reads: a2c's and reinforce's rollouts are one program
    return DataParallel(list(devices)).jit(make_prepare(prepare, ctx))


@functools.lru_cache(maxsize=32)
def _jitted_learn(stage: Stage, ctx: StageContext, devices: tuple):
    return DataParallel(list(devices)).jit(make_learn(stage, ctx)[0], donate_argnums=(0,))


@functools.lru_cache(maxsize=32)
def _jitted_update(stage: Stage, ctx: StageContext, devices: tuple):
    # keyed by the Stage itself, not its name: a Stage with another loss or prepare under the same
    # name gets its own update
    update_fn, _ = make_update(stage, ctx)
    return DataParallel(list(devices)).jit(update_fn, donate_argnums=(0,))


@functools.lru_cache(maxsize=32)
def _jitted_validation(stage: Stage, ctx: StageContext):
    """(params, frozen, extra, batch) -> (the stage's `validate` metric, valid questions) on one batch,
    deterministic (loss called with key=None)."""

    def score(params, frozen, extra, batch):
        everything = {**frozen, **params}
        data = stage.prepare(ctx, everything, extra, batch, jax.random.key(0))
        _, terms, metrics = stage.loss(ctx, everything, extra, data, None)
        n = jnp.sum(batch.questions.valid.astype(jnp.float32))
        return {**terms, **metrics}[stage.validate] * n, n

    return jax.jit(score)


def validation_score(stage: Stage, ctx: StageContext, params, frozen, extra, batches: "StageData") -> float:
    """The stage's `validate` metric over every question of `batches` (one pass, padding excluded)."""
    fn = _jitted_validation(stage, ctx)
    total, count = 0.0, 0.0
    for i in range(len(batches)):
        t, n = jax.device_get(fn(params, frozen, extra, batches.batch_at(i)))
        total, count = total + float(t), count + float(n)
    return total / max(count, 1.0)


def _progress(total, initial, desc, quiet):
    if quiet:
        return None
    from tqdm.auto import tqdm
    return tqdm(total=total, initial=initial, desc=desc, unit="upd", dynamic_ncols=True, file=sys.stderr)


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
    batches: "StageData"
    val_batches: Optional["StageData"]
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

    def __exit__(self, *exc):  # (without `with`: built.checkpoints.close())
        self.checkpoints.close()


def build_stage(stage_name: str, data: str | Dataset, run: str, config: TrainConfig, seed: int = 0,
                steps: Optional[int] = None, init_from: Optional[str] = None, devices=None,
                cache_dir: Optional[str] = None, quiet: bool = True) -> BuiltStage:
    """Set up stage `stage_name` in run folder `run` (created, or checked against this config): its
    frozen models from the finished stages of the run (or of `init_from`), its initial state (from
    the stage it starts from, then resumed from its last checkpoint), its jitted update and its
    batches (with the frozen-input cache built, kept in files under `cache_dir` if given).
    `steps` overrides the stage config's budget."""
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
    rd = RunDir.open(run, run_config(config, ds))
    camera = camera_for(config.agent)
    ctx = StageContext(Agent(config.agent), scfg, camera, path_length=int(ds.config.max_actions))
    dp = DataParallel(devices)
    dp.check_batch_size(scfg.batch_size, f"{type(scfg).__name__}.batch_size")

    frozen = dp.replicate(frozen_params(stage, config, camera, rd.path, init_from))
    state = template_state(stage, ctx, jax.random.fold_in(jax.random.key(seed), 1))
    if stage.init_from:
        start = load_stage_params([rd.path] + ([init_from] if init_from else []), stage.init_from, config, camera,
                                  stage.trains)
        if not start:
            raise StageOrderError(f"stage {stage_name!r} starts from the {stage.init_from!r} stage's parameters: "
                                  f"run `mindjax train {stage.init_from}` in {rd.path!r} first (or pass --from RUN_DIR)")
        state = TrainState.create(start, make_optimizer(scfg), state.key, extra=state.extra)
    ck = Checkpoints(os.path.join(rd.checkpoint_dir, stage_name), stage_checkpoint_config(config, stage_name, seed),
                     max_to_keep=2)
    try:
        state, step0 = ck.restore_latest(state)
        step0 = int(step0 or 0)
        # the stage's resolved config, as this command runs it (the budget may grow between
        # commands), once its checkpoint has accepted it: a refused start leaves the run as it was
        write_json_atomic(os.path.join(rd.path, f"config-{stage_name}.json"),
                          {"stage": stage_name, "config": config_to_dict(scfg), "seed": int(seed), "init_from": init_from})
        rd.truncate_metrics(step0 if step0 else None, stage_name)
        state = dp.replicate(state)
        update = jitted_update(stage, ctx, tuple(dp.mesh.devices.flat))
        batches = StageData(ds, scfg.batch_size, seed, box_class=stage.needs_box_classes, split=scfg.split,
                            questions=scfg.questions, target_fields=stage.rolls_out, progress=not quiet,
                            # recovery demonstrations are the train split's (the few-shot bc trains on val)
                            recovery=float(getattr(scfg, "recovery_share", 0.0)) if scfg.split == "train" else 0.0)
        val_batches = (StageData(ds, scfg.batch_size, seed, box_class=stage.needs_box_classes, split="val",
                                 target_fields=stage.rolls_out, progress=not quiet)
                       if _validates(stage, scfg) else None)
        # a finished stage (its budget reached, or stopped early on val) runs no update: no cache to build
        finished = step0 >= scfg.steps or (val_batches is not None and bool(jax.device_get(state.extra.val.stopped)))
        if stage.frozen_frames is not None and scfg.cache and stage.needed(config.agent.variant) and not finished:
            for d in (batches, val_batches):
                if d is not None:
                    d.cache = build_cache(stage, ctx, frozen, d, progress=not quiet, directory=cache_dir)
    except BaseException:
        ck.close()
        raise
    return BuiltStage(stage=stage, ctx=ctx, config=config, seed=int(seed), state=state, step0=step0, frozen=frozen,
                      update=update, batches=batches, val_batches=val_batches, run=rd, checkpoints=ck, dp=dp,
                      dataset=ds, init_from=init_from)


def guard(terms: dict, metrics: dict, step: int) -> None:
    """NonFiniteLossError naming `step` and the term when a loss term (every entry of `terms`) is
    NaN or inf; then the same for the gradient norm: a finite loss with a non-finite gradient has
    just made the parameters NaN, and they must not be checkpointed as the last good state."""
    check_finite(terms, step)
    check_finite({"grad_norm": metrics["grad_norm"]}, step)


def train_stage(built: BuiltStage, quiet: bool = False) -> dict:
    """Run `built`'s updates from `step0` to its budget (or its early stop): guard every loss term,
    log, validate, checkpoint; then write and return the stage's summary entry."""
    b, stage, scfg, rd = built, built.stage, built.ctx.config, built.run
    state = b.state
    stopped = b.validating and bool(jax.device_get(state.extra.val.stopped))
    bar = _progress(scfg.steps, b.step0, stage.name, quiet)
    frames_per_update = stage.frames(b.ctx)
    last = {}
    t_log, n_log = time.monotonic(), 0
    t_start = time.monotonic()
    for step in range(b.step0, scfg.steps if not stopped else b.step0):
        state, terms, metrics = b.update(state, b.frozen, b.dp.shard(b.batches.batch_at(step)))
        terms, metrics = jax.device_get((terms, metrics))
        guard(terms, metrics, step + 1)
        metrics = {**terms, **metrics}
        n_log += 1
        done = step + 1
        if b.validating and (done % scfg.val_every == 0 or done == scfg.steps):
            state, val = _validation_check(stage, b.ctx, scfg, state, b.frozen, b.val_batches, done)
            metrics = {**metrics, **val}
            stopped = bool(val["val_stopped"])
        last = metrics
        finish = done == scfg.steps or stopped
        if b.validating and finish:  # the stage's result: its best parameters on val
            state = state.replace(params=state.extra.val.params)
        if done % scfg.log_every == 0 or finish:
            dt = time.monotonic() - t_log
            rec = dict(metrics)
            rec["frames_per_s"] = frames_per_update * n_log / max(dt, 1e-9)
            rec["updates_per_s"] = n_log / max(dt, 1e-9)
            rd.log(done, rec, stage.name)
            t_log, n_log = time.monotonic(), 0
            if bar is not None:
                bar.set_postfix({stage.key_metric: f"{float(metrics[stage.key_metric]):.4g}"}, refresh=False)
        if done % scfg.checkpoint_every == 0 or finish:
            b.checkpoints.save(state, step=done)
        if bar is not None:
            bar.update(1)
        if stopped:
            break
    if bar is not None:
        bar.close()
    b.state = state
    if not last:  # no update ran: the stage had finished (its budget reached, or stopped early)
        done_before = rd.read_summary().get(stage.name)
        if done_before is not None and done_before.get("params_sha256") == params_sha256(jax.device_get(state.params)):
            return done_before  # its summary stays as the run that trained it wrote it
        last = {k: v for k, v in (rd.read_metrics(stage.name) or [{}])[-1].items()
                if k not in ("step", "stage", "frames_per_s", "updates_per_s")}  # as a run that ends here
    final = {k: v for k, v in last.items() if np.ndim(v) == 0}
    extra = {k: final[k] for k in stage.summary if k in final}
    final_step = scfg.steps
    if b.validating:
        v = jax.device_get(state.extra.val)
        final_step = int(jax.device_get(state.step))
        extra.update(val_best=float(v.best), val_best_step=int(v.best_step), stopped_early=bool(v.stopped))
    return rd.write_summary(stage.name, final_step, final, jax.device_get(state.params),
                            wall_time_s=time.monotonic() - t_start, seed=b.seed, devices=b.dp.size,
                            init_from=b.init_from, data=os.path.abspath(b.dataset.path), variant=b.config.agent.variant,
                            **extra)


def run_stage(stage_name: str, data: str | Dataset, run: str, config: TrainConfig, seed: int = 0,
              steps: Optional[int] = None, quiet: bool = False, init_from: Optional[str] = None,
              devices=None, cache_dir: Optional[str] = None) -> dict:
    """Train one stage to `steps` updates (default: the stage config's), resuming the run's
    checkpoint of that stage when there is one: `build_stage`, then `train_stage`. Returns the
    stage's summary entry. `cache_dir`: keep the stage's frozen-input cache in files there
    (mindjax.train.cache), not only in memory."""
    with build_stage(stage_name, data, run, config, seed=seed, steps=steps, init_from=init_from, devices=devices,
                     cache_dir=cache_dir, quiet=quiet) as built:
        return train_stage(built, quiet=quiet)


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


__all__ = ["run_stage", "build_stage", "train_stage", "BuiltStage", "STAGE_DEFS", "StageData", "StageOrderError",
           "CheckpointConfigError", "load_stage_params", "frozen_params", "dataset_fingerprint"]
