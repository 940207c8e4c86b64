"""The training stages, in pipeline order, and what is derived from their declarations.

Each stage is a module `mindjax/train/<name>.py` ending with `STAGE = Stage(...)`
(mindjax.train.stage): its config class, the models it trains and reads, its Data and Extra,
prepare and loss. Adding one is its own file plus its name in `MODULES` below; the stage list,
`TrainConfig`'s sections (mindjax.train.config), the CLI's choices, which stage's parameters stand
for a model (`PRODUCERS`), the navigation and pretraining stages and the experiments' stage lists
all follow.
"""

from __future__ import annotations

import importlib

from mindjax.train.agent import MODEL_NAMES
from mindjax.train.stage import Stage

# pipeline order: a stage may read the models of the stages before it
MODULES = ("perception", "vae", "imagery", "qa", "bc", "a2c", "reinforce", "dagger")


def _load(modules) -> dict[str, Stage]:
    out = {}
    for m in modules:
        stage = importlib.import_module(f"mindjax.train.{m}").STAGE
        if stage.name != m:
            raise TypeError(f"mindjax.train.{m}.STAGE is named {stage.name!r}: a stage is named after its module")
        if stage.init_from is not None and stage.init_from not in out:
            raise TypeError(f"stage {m!r} starts from {stage.init_from!r}, which is not an earlier stage")
        out[m] = stage
    return out


STAGE_DEFS: dict[str, Stage] = _load(MODULES)
STAGES: tuple[str, ...] = tuple(STAGE_DEFS)
STAGE_CONFIGS: dict[str, type] = {name: s.config for name, s in STAGE_DEFS.items()}


def _depth(stage: Stage) -> int:
    """How many stages' parameters this one starts from, transitively (bc 0, a2c 1)."""
    return 0 if stage.init_from is None else 1 + _depth(STAGE_DEFS[stage.init_from])


def producers(model: str) -> tuple[str, ...]:
    """The stages that train `model`, the one whose final parameters stand for it first: a stage
    that starts from another's parameters (a2c from bc) before it, then in pipeline order."""
    trainers = [(-_depth(s), i, name) for i, (name, s) in enumerate(STAGE_DEFS.items()) if model in s.trains]
    return tuple(name for _, _, name in sorted(trainers))


def stage_steps(steps: dict) -> dict:
    """{stage: updates} for every stage in pipeline order: `steps`' where it names the stage, the
    stage config's own default elsewhere (a stage added to the registry runs in every budget).
    An unknown stage name is refused."""
    unknown = sorted(set(steps) - set(STAGES))
    if unknown:
        raise ValueError(f"step budget: unknown stages {unknown}; stages: {list(STAGES)}")
    return {s: int(steps[s]) if s in steps else STAGE_CONFIGS[s]().steps for s in STAGES}


# which stage's final parameters stand for a model, latest first
PRODUCERS: dict[str, tuple[str, ...]] = {m: producers(m) for m in MODEL_NAMES}
# the stages that train the navigator: what `mindjax eval --stage` picks from (the first finished)
NAV_STAGES: tuple[str, ...] = PRODUCERS["navigator"]
# the stages the navigators read but do not train: what an experiment shares across its runs
PRETRAIN_STAGES: tuple[str, ...] = tuple(n for n, s in STAGE_DEFS.items() if "navigator" not in s.trains)
# the stages that start from another stage's parameters (the RL fine-tuning)
FINETUNE_STAGES: tuple[str, ...] = tuple(n for n, s in STAGE_DEFS.items() if s.init_from is not None)

__all__ = ["MODULES", "STAGE_DEFS", "STAGES", "STAGE_CONFIGS", "PRODUCERS", "NAV_STAGES", "PRETRAIN_STAGES",
           "FINETUNE_STAGES", "producers", "stage_steps"]
