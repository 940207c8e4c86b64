"""Typed, validated configs of the training stages, and `--config` overrides.

    TrainConfig(agent=AgentConfig, perception=..., vae=..., imagery=..., qa=..., bc=..., a2c=..., reinforce=...)
    cfg = load_config(dataset, variant="mind", size="paper", overrides={"vae.beta": 2.0, "bc.steps": 500})

Every stage has `steps`, `batch_size`, `lr`, `grad_clip`, `log_every` and `checkpoint_every`.
A bad value fails at construction with a message naming the field (e.g. `BCConfig.master_accuracy`).
`--config FILE` is a JSON object of dotted overrides ({"a2c.entropy_coef": 0.01, "agent.size": "small"})
or of nested sections ({"a2c": {"entropy_coef": 0.01}}).
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any, Mapping

from mindjax import checks
from mindjax.data.expert import SPAWN_LEVELS
from mindjax.data.vocab import ANSWER_VOCAB, MAX_QUESTION_TOKENS, QUESTION_VOCAB
from mindjax.train.agent import VARIANTS, AgentConfig
from mindjax.train.rewards import RewardConfig

STAGES = ("perception", "vae", "imagery", "qa", "bc", "a2c", "reinforce")
LEVEL_NAMES = SPAWN_LEVELS


@dataclasses.dataclass(frozen=True)
class StageConfig:
    steps: int = 200
    batch_size: int = 16
    lr: float = 1e-4
    grad_clip: float = 10.0  # global-norm clipping of the gradient
    log_every: int = 10
    checkpoint_every: int = 50
    split: str = "train"  # the questions trained on (the few-shot experiment trains on "val")
    questions: int = 0  # train on the first N questions of a fixed (seed-free) shuffle of the split; 0: all
    cache: bool = True  # stages with frozen inputs compute them once (mindjax.train.cache); False: every update

    def __post_init__(self):
        checks.positive_int(self, "steps", "batch_size", "log_every", "checkpoint_every")
        checks.number(self, "lr", "grad_clip")
        checks.one_of(self, "split", ("train", "val", "test"))
        checks.non_negative_int(self, "questions")
        checks.boolean(self, "cache")


@dataclasses.dataclass(frozen=True)
class PerceptionStageConfig(StageConfig):
    steps: int = 1500
    batch_size: int = 32
    lr: float = 1e-3


@dataclasses.dataclass(frozen=True)
class VAEStageConfig(StageConfig):
    batch_size: int = 32
    lr: float = 1e-4  # the paper's
    beta: float = 1.0  # weight of the KL term (beta-VAE)
    # nats per latent dimension the KL term does not charge (VAE.loss; Kingma et al. 2016). Measured
    # on the tiny preset's val frames after 1500 updates of 16 at lr 1e-3 (size small, 32-d codes):
    # reconstruction MSE / mean-frame MSE 0.47 at 0 (the plain beta-VAE), 0.40 at 1, 0.37 at 2,
    # 0.34 at 4; at 2 the imagery trained on its codes beats copying the present by more (test
    # split: decoded MSE 0.78x the copy's, NLL 0.85 vs 1.20, against 0.88x and 0.94 vs 1.28 at 0)
    free_bits: float = 2.0

    def __post_init__(self):
        super().__post_init__()
        checks.number(self, "beta", "free_bits", allow_zero=True)


@dataclasses.dataclass(frozen=True)
class ImageryStageConfig(StageConfig):
    lr: float = 1e-5  # the paper's
    grad_clip: float = 1.0
    ahead: int = 5  # k: the target is the code k actions ahead
    window: int = 32  # actions per training sequence (a random window of the expert path)

    def __post_init__(self):
        super().__post_init__()
        checks.positive_int(self, "ahead", "window")


@dataclasses.dataclass(frozen=True)
class QAStageConfig(StageConfig):
    steps: int = 6000  # on frozen features computed once (mindjax.train.cache): about 2 minutes on 2 cores
    batch_size: int = 32
    lr: float = 1e-3
    val_every: int = 100  # updates between accuracy checks on the val split (0: no validation)
    patience: int = 15  # stop after this many checks without a better val accuracy (0: never stop early)

    def __post_init__(self):
        super().__post_init__()
        checks.non_negative_int(self, "val_every", "patience")


@dataclasses.dataclass(frozen=True)
class BCStageConfig(StageConfig):
    lr: float = 1e-3
    window: int = 50  # actions per segment (static shape): the farthest spawn from the end, the last level
    spawn: str = "uniform"  # a segment's fresh start: "uniform" in 1 .. level actions before the end, or "level"
    inflection_weight: float = 3.2  # loss weight of steps where the expert's action changes (1: off); Wijmans et al.
    curriculum_start: int = 5  # actions from the target at the first level
    curriculum_step: int = 5  # back off this many more actions once a level is mastered
    master_accuracy: float = 0.9  # mastered: teacher-forced greedy action accuracy over a check window
    check_every: int = 20  # updates per mastery check (the accuracy is averaged over them)
    level_patience: int = 0  # > 0: a level held for this many checks advances anyway (0: mastery only)

    def __post_init__(self):
        super().__post_init__()
        checks.positive_int(self, "window", "curriculum_start", "curriculum_step", "check_every")
        checks.non_negative_int(self, "level_patience")
        if not 0 < self.master_accuracy <= 1:
            checks.bad(self, "master_accuracy", "must lie in (0, 1]")
        checks.one_of(self, "spawn", ("uniform", "level"))
        checks.number(self, "inflection_weight")


@dataclasses.dataclass(frozen=True)
class RLStageConfig(StageConfig):
    """Shared by a2c and reinforce: full episodes of up to `max_actions` actions per update."""

    lr: float = 1e-4  # the paper's (A3C fine-tuning)
    max_actions: int = 50  # N of the rollout; an episode still running then is truncated
    spawn_levels: tuple[str, ...] = ("T-10", "T-30", "T-50")  # episodes start from these spawns
    gamma: float = 0.99
    entropy_coef: float = 0.001
    rewards: RewardConfig = RewardConfig()

    def __post_init__(self):
        super().__post_init__()
        checks.positive_int(self, "max_actions")
        checks.number(self, "entropy_coef", allow_zero=True)
        if not 0 <= self.gamma <= 1:
            checks.bad(self, "gamma", "must lie in [0, 1]")
        if (not isinstance(self.spawn_levels, tuple) or not self.spawn_levels
                or any(s not in LEVEL_NAMES for s in self.spawn_levels)):
            checks.bad(self, "spawn_levels", f"must be a non-empty tuple of {list(LEVEL_NAMES)}")
        if not isinstance(self.rewards, RewardConfig):
            checks.bad(self, "rewards", "must be a RewardConfig")


@dataclasses.dataclass(frozen=True)
class A2CStageConfig(RLStageConfig):
    gae_lambda: float = 1.0  # the paper's
    value_coef: float = 0.5

    def __post_init__(self):
        super().__post_init__()
        if not 0 <= self.gae_lambda <= 1:
            checks.bad(self, "gae_lambda", "must lie in [0, 1]")
        checks.number(self, "value_coef", allow_zero=True)


@dataclasses.dataclass(frozen=True)
class ReinforceStageConfig(RLStageConfig):
    baseline_decay: float = 0.9
    # EmbodiedQA's shaped reward: the progressive distance reward plus the terminal answer reward
    rewards: RewardConfig = RewardConfig(use_planned=False)

    def __post_init__(self):
        super().__post_init__()
        if not 0 <= self.baseline_decay < 1:
            checks.bad(self, "baseline_decay", "must lie in [0, 1)")


STAGE_CONFIGS = {"perception": PerceptionStageConfig, "vae": VAEStageConfig, "imagery": ImageryStageConfig,
                 "qa": QAStageConfig, "bc": BCStageConfig, "a2c": A2CStageConfig, "reinforce": ReinforceStageConfig}


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    agent: AgentConfig = AgentConfig()
    perception: PerceptionStageConfig = PerceptionStageConfig()
    vae: VAEStageConfig = VAEStageConfig()
    imagery: ImageryStageConfig = ImageryStageConfig()
    qa: QAStageConfig = QAStageConfig()
    bc: BCStageConfig = BCStageConfig()
    a2c: A2CStageConfig = A2CStageConfig()
    reinforce: ReinforceStageConfig = ReinforceStageConfig()

    def stage(self, name: str) -> StageConfig:
        if name not in STAGES:
            raise ValueError(f"unknown stage {name!r}; stages: {list(STAGES)}")
        return getattr(self, name)


# ----------------------------------------------------------------------------- overrides

def _replace_path(obj, path: list[str], value, full: str):
    head = path[0]
    if not dataclasses.is_dataclass(obj) or head not in {f.name for f in dataclasses.fields(obj)}:
        known = [f.name for f in dataclasses.fields(obj)] if dataclasses.is_dataclass(obj) else []
        raise ValueError(f"--config: unknown field {full!r} ({head!r} is not one of {known})")
    cur = getattr(obj, head)
    if len(path) > 1:
        return dataclasses.replace(obj, **{head: _replace_path(cur, path[1:], value, full)})
    if dataclasses.is_dataclass(cur) and isinstance(value, Mapping):
        new = cur
        for k, v in value.items():
            new = _replace_path(new, [k], v, f"{full}.{k}")
        return dataclasses.replace(obj, **{head: new})
    if isinstance(cur, tuple) and isinstance(value, list):
        value = tuple(value)
    if isinstance(cur, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    return dataclasses.replace(obj, **{head: value})


def flatten_overrides(overrides: Mapping[str, Any], prefix: str = "") -> dict:
    """{"a2c": {"lr": 1e-3}} -> {"a2c.lr": 1e-3} (sections of the stage configs and the agent)."""
    out = {}
    for k, v in overrides.items():
        name = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping) and name.count(".") < 1 and name in ("agent",) + STAGES:
            out.update(flatten_overrides(v, name))
        else:
            out[name] = v
    return out


def read_config_file(path: str) -> dict:
    if not os.path.isfile(path):
        raise ValueError(f"--config: no such file {path!r}")
    try:
        with open(path) as f:
            d = json.load(f)
    except json.JSONDecodeError as e:
        raise ValueError(f"--config: {path} is not valid JSON ({e})") from None
    if not isinstance(d, dict):
        raise ValueError(f"--config: {path} must hold a JSON object of overrides")
    return d


def load_config(variant: str = "mind", size: str = "paper", overrides: Mapping[str, Any] | None = None,
                image_size: int = 64) -> TrainConfig:
    """The resolved TrainConfig of a run: the agent sized to the dataset vocabularies, the stage
    defaults, then the overrides (dotted names). `agent.variant`, `agent.size` and `agent.image_size`
    may be given as overrides too."""
    flat = flatten_overrides(dict(overrides or {}))
    variant = flat.pop("agent.variant", variant)
    size = flat.pop("agent.size", size)
    image_size = flat.pop("agent.image_size", image_size)
    if variant not in VARIANTS:
        raise ValueError(f"agent.variant: must be one of {list(VARIANTS)} (got {variant!r})")
    agent = AgentConfig.create(variant, vocab_size=len(QUESTION_VOCAB.tokens), num_answers=len(ANSWER_VOCAB.tokens),
                               max_len=MAX_QUESTION_TOKENS, image_size=image_size, size=size)
    cfg = TrainConfig(agent=agent)
    for name, value in sorted(flat.items()):
        cfg = _replace_path(cfg, name.split("."), value, name)
    return cfg
