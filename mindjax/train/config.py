"""Typed, validated configs of the training stages, and `--config` overrides.

    TrainConfig(agent=AgentConfig, perception=..., vae=..., imagery=..., qa=..., bc=..., a2c=..., reinforce=..., dagger=...)
    cfg = load_config(variant="mind", size="paper", overrides={"vae.beta": 2.0, "bc.steps": 500})

TrainConfig has one section per stage of the registry (mindjax.train.registry), holding the
config class that stage's module declares. Every stage has `steps`, `batch_size`, `lr`,
`grad_clip`, `log_every` and `checkpoint_every` (mindjax.train.stage.StageConfig).
A bad value fails at construction with a message naming the field (e.g. `BCStageConfig.master_accuracy`).
`--config FILE` is a JSON object of dotted overrides ({"a2c.entropy_coef": 0.01, "agent.size": "small"})
or of nested sections ({"a2c": {"entropy_coef": 0.01}}); `--set a2c.entropy_coef=0.01` (repeatable,
`parse_set`) goes over it. An unknown field or a value of the wrong type is refused naming the field.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any, Mapping

from mindjax.data.vocab import ANSWER_VOCAB, MAX_QUESTION_TOKENS, QUESTION_VOCAB
from mindjax.train.agent import VARIANTS, AgentConfig
from mindjax.train.registry import STAGE_CONFIGS, STAGES
from mindjax.train.stage import StageConfig


def _stage(self, name: str) -> StageConfig:
    """The config of stage `name`."""
    if name not in STAGES:
        raise ValueError(f"unknown stage {name!r}; stages: {list(STAGES)}")
    return getattr(self, name)


# the agent, then one section per stage of the registry (mindjax.train.registry), named after it and
# holding its config class (BCStageConfig for "bc", ...), each at its defaults
TrainConfig = dataclasses.make_dataclass(
    "TrainConfig",
    [("agent", AgentConfig, dataclasses.field(default_factory=AgentConfig))]
    + [(name, cls, dataclasses.field(default_factory=cls)) for name, cls in STAGE_CONFIGS.items()],
    frozen=True, namespace={"stage": _stage, "__module__": __name__})
TrainConfig.__doc__ = ("TrainConfig(agent=AgentConfig(), perception=PerceptionStageConfig(), vae=..., ...): the "
                       "agent and every stage's config, one field per stage of the registry.")


# ----------------------------------------------------------------------------- overrides

def _replace_path(obj, path: list[str], value, full: str):
    head = path[0]
    if not dataclasses.is_dataclass(obj) or head not in {f.name for f in dataclasses.fields(obj)}:
        known = [f.name for f in dataclasses.fields(obj)] if dataclasses.is_dataclass(obj) else []
        raise ValueError(f"config field {full!r}: unknown ({head!r} is not one of {known})")
    cur = getattr(obj, head)
    if len(path) > 1:
        return dataclasses.replace(obj, **{head: _replace_path(cur, path[1:], value, full)})
    if dataclasses.is_dataclass(cur) and isinstance(value, Mapping):
        new = cur
        for k, v in value.items():
            new = _replace_path(new, [k], v, f"{full}.{k}")
        return dataclasses.replace(obj, **{head: new})
    field = next(f for f in dataclasses.fields(obj) if f.name == head)
    return dataclasses.replace(obj, **{head: _typed(cur, value, str(field.type), full)})


def _typed(cur, value, annotation: str, full: str):
    """`value` as the type of the field's current value `cur`: an int where a float stands, a list
    where a tuple stands; a ValueError naming the field when the types disagree (a string for a
    number, a number for a flag), so that a mistyped override fails before anything runs."""
    if value is None and ("None" in annotation or "Optional" in annotation or cur is None):
        return None
    if cur is None:  # an optional field at its default: any value its own checks accept
        return tuple(value) if isinstance(value, list) else value
    if isinstance(cur, tuple) and isinstance(value, (list, tuple)):
        return tuple(value)
    if isinstance(cur, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    ok = isinstance(value, bool) if isinstance(cur, bool) else (
        isinstance(value, type(cur)) and not (isinstance(value, bool) and not isinstance(cur, bool)))
    if not ok:
        raise ValueError(f"config field {full!r}: expects {type(cur).__name__} (like its default {cur!r}), "
                         f"got {type(value).__name__} {value!r}")
    return value


def parse_set(items) -> dict:
    """`--set key=value` items as overrides: the value read as JSON (1e-3, true, [\"progress\"],
    null), else as a string (`--set agent.variant=pacman`)."""
    out = {}
    for item in items or ():
        key, eq, raw = str(item).partition("=")
        if not eq or not key.strip():
            raise ValueError(f"--set {item!r}: expects KEY=VALUE, e.g. --set bc.lr=1e-3")
        try:
            out[key.strip()] = json.loads(raw)
        except json.JSONDecodeError:
            out[key.strip()] = raw
    return out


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
