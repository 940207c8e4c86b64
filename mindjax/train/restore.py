"""What a run and its checkpoints must agree with, and a stage's parameters across run folders.

- A run folder's config.json (`run_config`) holds the agent config and the dataset's fingerprint;
  a folder written for another agent or dataset is refused, naming the field.
- A stage's checkpoints (`stage_checkpoint_config`) agree on the agent, the stage's fields but
  those it may resume under a change of (`StageConfig.RESUMABLE_FIELDS`), and the seed.
- Frozen models (`frozen_params`) come from the finished stages of this run, or of `init_from`
  (another run folder, e.g. a shared pretraining run, and those it took models from); their
  configs are checked model by model, with the sub-configs each stage declares it was trained
  against (`Stage.agrees_with`).
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Optional

import jax

from mindjax.data.storage import Dataset
from mindjax.sim.camera import CameraConfig
from mindjax.train.agent import Agent
from mindjax.train.checkpoint import (
    CheckpointConfigError, CheckpointDamagedError, Checkpoints, TrainState, config_to_dict,
)
from mindjax.train.config import TrainConfig
from mindjax.train.registry import PRODUCERS, STAGE_DEFS
from mindjax.train.runs import RunDir, dataset_fingerprint
from mindjax.train.stage import Stage, StageContext, make_optimizer


class StageOrderError(RuntimeError):
    """A stage needs parameters of a stage that has not finished (in this run or --from)."""


def run_config(cfg: TrainConfig, ds: Dataset) -> dict:
    return {"agent": config_to_dict(cfg.agent), "dataset": run_config_dataset(ds)}


def check_same_dataset(init_from: str, ds: Dataset) -> None:
    """CheckpointConfigError naming `dataset.fingerprint` when the run folder `init_from` was
    trained on another dataset than `ds` (its models would be frozen or fine-tuned on data they were
    not made for); `--from-other-dataset` asks for that start explicitly."""
    with open(os.path.join(init_from, "config.json")) as f:
        theirs = json.load(f).get("dataset", {})
    ours = run_config_dataset(ds)
    diff = [f"dataset.{k}" for k in ("fingerprint",) if theirs.get(k) != ours[k]]
    if diff:
        detail = (f"dataset.fingerprint: --from has {theirs.get('fingerprint', '<absent>')!r} "
                  f"(preset {theirs.get('preset', '?')!r}), this run has {ours['fingerprint']!r} "
                  f"(preset {ours['preset']!r}, {ds.path!r})")
        raise CheckpointConfigError(init_from, diff, detail + "; pass --from-other-dataset to start from it anyway",
                                    what="--from")


def run_config_dataset(ds: Dataset) -> dict:
    return {"fingerprint": dataset_fingerprint(ds), "preset": ds.config.preset}


def stage_checkpoint_config(cfg: TrainConfig, stage: str, seed: int) -> dict:
    """What a stage's checkpoints must agree on to be resumed: the agent, the stage's fields
    except those it resumes under a change of (its logging cadence and its step budget, which may
    grow between commands, unless a decaying learning rate reads it: its schedule would change
    under the updates already done), and the seed (not --from: the frozen models it supplies are
    checked when they are loaded)."""
    scfg = cfg.stage(stage)
    s = config_to_dict(scfg)
    for f in scfg.RESUMABLE_FIELDS:
        if not (f == "steps" and scfg.schedule_reads_steps):
            s.pop(f, None)
    return {"agent": config_to_dict(cfg.agent), "stage": s, "seed": int(seed)}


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
    st = STAGE_DEFS[stage]
    for path in run_roots(run_paths):
        if not path or not _finished(path, stage):
            continue
        ck = Checkpoints(os.path.join(path, "checkpoints", stage), {"agent": config_to_dict(cfg.agent)})
        try:
            step = ck.latest_step()
            if step is None:
                continue
            # the state's structure is the one the stage was trained with: its optimizer's as saved
            scfg = cfg.stage(stage)
            saved = ck.saved_config(step).get("stage", {})
            scfg = dataclasses.replace(scfg, **{f: saved[f] for f in scfg.OPTIMIZER_FIELDS if f in saved})
            template = abstract_state(st, StageContext(Agent(cfg.agent), scfg, camera))
            only = tuple(f"agent.{m}" for m in tuple(models) + st.agrees_with)
            problems = ck.damaged_files(step)
            if not problems:
                try:
                    state = ck.restore(template, step, only=only)
                except CheckpointConfigError:
                    raise
                except Exception as e:  # damage the file table cannot see (a step saved without one)
                    problems = [f"unreadable: {type(e).__name__}: {str(e).splitlines()[0][:200] if str(e) else ''}"]
            if problems:
                raise CheckpointDamagedError(ck.directory, [(step, problems)], (
                    f"the finished {stage!r} stage's checkpoint is damaged: run `mindjax train {stage}` on "
                    f"{path!r} again to redo its last updates from its newest intact step"))
        finally:
            ck.close()
        return {m: state.params[m] for m in models}
    return {}


def frozen_params(stage: Stage, cfg: TrainConfig, camera, run_path: str, init_from: Optional[str]) -> dict:
    """The parameters of every model `stage` reads frozen, from the latest of its producers
    (`PRODUCERS`) that has finished in `run_path` or `init_from`; StageOrderError naming the stage
    to run when one has none."""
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


def initial_params(stage: Stage, cfg: TrainConfig, camera, run_path: str, init_from: Optional[str]) -> dict:
    """The parameters `stage` starts from (`Stage.init_from`: a2c from bc's), from `run_path` or
    `init_from`; StageOrderError naming the stage to run when it has not finished there."""
    start = load_stage_params([run_path] + ([init_from] if init_from else []), stage.init_from, cfg, camera,
                              stage.trains)
    if not start:
        raise StageOrderError(f"stage {stage.name!r} starts from the {stage.init_from!r} stage's parameters: "
                              f"run `mindjax train {stage.init_from}` in {run_path!r} first (or pass --from RUN_DIR)")
    return start
