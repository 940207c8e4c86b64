"""Train state, orbax checkpoints with the config beside them, the NaN/inf guard, parameter fingerprints.

    TrainState                    params, opt_state, step, key: one pytree, what a jitted update maps
    Checkpoints(dir, config)      orbax `CheckpointManager`: save(state), restore_latest(template)
    CheckpointConfigError         a checkpoint written under another config (names the field)
    CheckpointDamagedError        no intact checkpoint to resume from (names each damaged step and file)
    check_finite(losses, step)    NonFiniteLossError naming the step and the loss term
    params_sha256(tree)           sha256 over a pytree's leaves in a fixed order

Typed PRNG keys are stored as their key data and re-wrapped on restore, so a restored state is
bitwise the state that was saved. Each step's folder also holds the size and sha256 of every file
orbax wrote (FILES), so that a damaged or truncated file is named before orbax reads it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
from typing import Any, Mapping, Optional, Sequence

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from mindjax.data.storage import file_sha256


@flax.struct.dataclass
class TrainState:
    params: Any
    opt_state: Any
    step: jax.Array  # () int32, number of updates applied
    key: jax.Array  # typed PRNG key (jax.random.key)
    extra: Any = flax.struct.field(default_factory=dict)  # stage state carried between updates (curriculum, baseline)

    @classmethod
    def create(cls, params, optimizer, key, extra=None) -> "TrainState":
        """A fresh state: `optimizer` is an optax GradientTransformation."""
        return cls(params=params, opt_state=optimizer.init(params), step=jnp.int32(0), key=key,
                   extra={} if extra is None else extra)


# ----------------------------------------------------------------------------- configs as JSON

def config_to_dict(config: Any) -> dict:
    """A config (a dataclass, nested dataclasses, or a mapping) as a JSON-ready dict."""
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        d = {"__type__": type(config).__name__}
        for f in dataclasses.fields(config):
            d[f.name] = config_to_dict(getattr(config, f.name))
        return d
    if isinstance(config, Mapping):
        return {str(k): config_to_dict(v) for k, v in config.items()}
    if isinstance(config, (list, tuple)):
        return [config_to_dict(v) for v in config]
    if isinstance(config, (np.generic,)):
        return config.item()
    if config is None or isinstance(config, (bool, int, float, str)):
        return config
    raise TypeError(f"config_to_dict: cannot store a {type(config).__name__} ({config!r}) as JSON")


def config_from_dict(cls, d: Mapping) -> Any:
    """The inverse of `config_to_dict` for a dataclass type `cls` (nested dataclasses and tuples
    rebuilt from their field types)."""
    import typing

    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in d:
            continue
        v, t = d[f.name], hints.get(f.name)
        if dataclasses.is_dataclass(t) and isinstance(v, Mapping):
            v = config_from_dict(t, v)
        elif isinstance(v, list):
            v = tuple(v)
        kwargs[f.name] = v
    return cls(**kwargs)


def _normalised(config: Any) -> Any:
    return json.loads(json.dumps(config_to_dict(config), sort_keys=True))


def config_differences(saved: Any, current: Any, prefix: str = "") -> list[str]:
    """Dotted names of the fields where two (JSON-normalised) configs differ, e.g. 'navigator.hidden'."""
    if isinstance(saved, dict) and isinstance(current, dict):
        out = []
        for k in sorted(set(saved) | set(current)):
            name = f"{prefix}.{k}" if prefix else k
            if k not in saved or k not in current:
                out.append(name)
            else:
                out += config_differences(saved[k], current[k], name)
        return out
    if isinstance(saved, list) and isinstance(current, list) and len(saved) == len(current):
        out = []
        for i, (a, b) in enumerate(zip(saved, current)):
            out += config_differences(a, b, f"{prefix}[{i}]")
        return out
    return [] if saved == current else [prefix or "<config>"]


def describe_differences(saved: Any, current: Any, fields: list[str], labels=("checkpoint", "this run")) -> str:
    """'field: checkpoint has X, this run has Y; ...' for the named fields."""
    def get(tree, name):
        for part in name.replace("[", ".[").split("."):
            if part.startswith("["):
                tree = tree[int(part[1:-1])] if isinstance(tree, list) and int(part[1:-1]) < len(tree) else "<absent>"
            else:
                tree = tree.get(part, "<absent>") if isinstance(tree, dict) else "<absent>"
        return tree

    return "; ".join(f"{f}: {labels[0]} has {get(saved, f)!r}, {labels[1]} has {get(current, f)!r}" for f in fields)


class CheckpointConfigError(ValueError):
    """A checkpoint (or a run folder) was written under a config that differs from this run's.
    `fields` lists the differing fields by dotted name."""

    def __init__(self, directory: str, fields: list[str], detail: str, what: str = "the checkpoint"):
        self.fields = fields
        super().__init__(f"refusing {what} in {directory!r}: its config differs in field(s) "
                         f"{', '.join(fields)} ({detail}); use another run folder or the same config")


class CheckpointDamagedError(ValueError):
    """No checkpoint of a stage can be read: `damaged` lists (step, [problem, ...]) newest first.
    Nothing is moved or deleted."""

    def __init__(self, directory: str, damaged: list, advice: Optional[str] = None):
        self.damaged = damaged
        what = "; ".join(f"step {step}: {_listed(problems)}" for step, problems in damaged)
        advice = advice or ("no intact checkpoint to resume from; nothing was moved or deleted: restore the "
                            "files, or move the step folders aside to start the stage afresh")
        super().__init__(f"damaged checkpoint in {directory!r} ({what}): {advice}")


# ----------------------------------------------------------------------------- NaN / inf guard

class NonFiniteLossError(FloatingPointError):
    def __init__(self, step: int, term: str, value: float):
        self.step, self.term, self.value = step, term, value
        super().__init__(f"step {step}: loss term {term!r} is {value} (not finite); "
                         f"stopping, the last good checkpoint is kept")


def check_finite(losses: Mapping[str, Any], step: int) -> None:
    """Raise NonFiniteLossError naming `step` and the first (by name) term of `losses` that is NaN or
    inf (a term may be an array: any non-finite entry counts). Fetches the values to the host."""
    for term in sorted(losses):
        v = np.asarray(jax.device_get(losses[term]))
        if not np.all(np.isfinite(v)):
            bad = v[~np.isfinite(v)].ravel()[0] if v.ndim else v
            raise NonFiniteLossError(int(step), term, float(bad))


# ----------------------------------------------------------------------------- fingerprints

def _is_key(x) -> bool:
    return isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def params_sha256(tree: Any) -> str:
    """sha256 over the leaves of a pytree, in the fixed order of their key paths (sorted), each
    hashed with its path, dtype, shape and C-order bytes. Equal for bitwise-equal trees, different
    when any single value, shape, dtype or name differs. Typed PRNG keys hash their key data."""
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    items = sorted(((jax.tree_util.keystr(p), leaf) for p, leaf in leaves), key=lambda x: x[0])
    h = hashlib.sha256()
    for path, leaf in items:
        if _is_key(leaf):
            leaf = jax.random.key_data(leaf)
        a = np.ascontiguousarray(np.asarray(jax.device_get(leaf)))
        h.update(f"{path}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


# ----------------------------------------------------------------------------- checkpoints

def _to_savable(tree):
    return jax.tree_util.tree_map(lambda x: jax.random.key_data(x) if _is_key(x) else x, tree)


def _from_savable(tree, template):
    def back(saved, tmpl):
        if _is_key(tmpl):
            return jax.random.wrap_key_data(jnp.asarray(saved), impl=jax.random.key_impl(tmpl))
        return saved
    return jax.tree_util.tree_map(back, tree, template)


def _abstract(tree):
    """The restore target of `tree`, whose leaves are arrays or jax.ShapeDtypeStructs (from
    `jax.eval_shape`): one without a sharding is placed as a fresh array is, so that a state
    restored into shapes enters a jitted function exactly as one restored into arrays (the same
    compiled program)."""
    def spec(x):
        if isinstance(x, jax.ShapeDtypeStruct):
            sharding = x.sharding or jax.sharding.SingleDeviceSharding(jax.devices()[0])
            return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding)
        x = jnp.asarray(x) if not isinstance(x, jax.Array) else x
        return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=getattr(x, "sharding", None))
    return jax.tree_util.tree_map(spec, _to_savable(tree))


FILES = "mindjax_files.json"  # in each step's folder: {path: [size, sha256]} of the files orbax wrote
# the `config` item is left out of the table: it is read and compared field by field, so that a
# checkpoint of another config is named by the differing field (CheckpointConfigError), and one
# that cannot be parsed is reported as unreadable
_UNHASHED = ("config",)


def _hashed(rel: str) -> bool:
    return rel != FILES and rel.split(os.sep, 1)[0] not in _UNHASHED


def _file_table(folder: str) -> dict:
    out = {}
    for root, _, files in os.walk(folder):
        for name in files:
            path = os.path.join(root, name)
            rel = os.path.relpath(path, folder)
            if _hashed(rel):
                out[rel] = [os.path.getsize(path), file_sha256(path)]
    return out


def _listed(problems: list[str], n: int = 3) -> str:
    return ", ".join(problems[:n]) + (f" and {len(problems) - n} more" if len(problems) > n else "")


def _move_aside(folder: str) -> str:
    """Rename a step folder to `<step>.damaged` (`.damaged-2`, ... when taken): kept, out of orbax's view."""
    target, n = f"{folder}.damaged", 1
    while os.path.exists(target):
        n += 1
        target = f"{folder}.damaged-{n}"
    os.rename(folder, target)
    return target


class Checkpoints:
    """Orbax `CheckpointManager` over `<directory>/<step>/{state,config}`; `writer`: the run's
    writer, which removes a save's temporary folder left by a kill.

    Every checkpoint carries the run's resolved config; restoring one saved under a different
    config raises CheckpointConfigError naming the differing field. Saves are waited for (a
    checkpoint on disk is complete before the next update runs), so a killed run keeps its last
    good checkpoint. A stage calls `check_finite(losses, step)` before `save`, so a NaN/inf step
    raises before it can be checkpointed and the last checkpoint on disk stays the last good one."""

    def __init__(self, directory: str, config: Any, max_to_keep: Optional[int] = 3, save_interval_steps: int = 1,
                 writer: bool = False):
        if max_to_keep is not None and (isinstance(max_to_keep, bool) or not isinstance(max_to_keep, int) or max_to_keep <= 0):
            raise ValueError(f"Checkpoints.max_to_keep: must be a positive integer or None (got {max_to_keep!r})")
        self.directory = os.path.abspath(directory)
        self.config = _normalised(config)
        # the run's one writer (mindjax.train.runs: it holds the run folder's lock) removes the
        # temporary folder of a save that a kill cut short; a reader leaves another run's folders alone
        options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, save_interval_steps=save_interval_steps,
                                               create=True, enable_async_checkpointing=False,
                                               cleanup_tmp_directories=writer)
        self.manager = ocp.CheckpointManager(self.directory, options=options, item_names=("state", "config"))

    def all_steps(self) -> list[int]:
        return sorted(self.manager.all_steps())

    def latest_step(self) -> Optional[int]:
        return self.manager.latest_step()

    def save(self, state: TrainState, step: Optional[int] = None, force: bool = False) -> bool:
        """Save `state` at `step` (default: state.step). Returns whether a checkpoint was written."""
        step = int(jax.device_get(state.step)) if step is None else int(step)
        saved = self.manager.save(step, args=ocp.args.Composite(
            state=ocp.args.StandardSave(_to_savable(state)), config=ocp.args.JsonSave(self.config)), force=force)
        self.manager.wait_until_finished()
        if saved:
            folder = self.step_dir(step)
            table, tmp = _file_table(folder), os.path.join(folder, f".{FILES}.tmp")
            with open(tmp, "w") as f:
                json.dump(table, f, sort_keys=True)
            os.replace(tmp, os.path.join(folder, FILES))
        return bool(saved)

    def step_dir(self, step: int) -> str:
        return os.path.join(self.directory, str(int(step)))

    def damaged_files(self, step: int) -> list[str]:
        """What differs in step `step`'s folder from the file table written when it was saved: each
        file missing, truncated or changed, by its path in the folder; [] for an intact step (or one
        saved without a table, which restore then reads as it is)."""
        folder = self.step_dir(step)
        table_path = os.path.join(folder, FILES)
        if not os.path.exists(table_path):
            return []
        try:
            with open(table_path) as f:
                table = json.load(f)
        except (OSError, ValueError):
            return [f"{FILES} (unreadable)"]
        problems = []
        for rel, (size, digest) in sorted(table.items()):
            if not _hashed(rel):
                continue
            path = os.path.join(folder, rel)
            if not os.path.isfile(path):
                problems.append(f"{rel} (missing)")
            elif os.path.getsize(path) != size:
                problems.append(f"{rel} ({os.path.getsize(path)} of {size} bytes)")
            elif file_sha256(path) != digest:
                problems.append(f"{rel} (contents changed)")
        return problems

    def saved_config(self, step: int) -> dict:
        return self.manager.restore(step, args=ocp.args.Composite(config=ocp.args.JsonRestore()))["config"]

    def check_config(self, step: int, only: Optional[Sequence[str]] = None) -> None:
        """Raise CheckpointConfigError when the config saved at `step` differs from this one; `only`
        restricts the comparison to the named (dotted) sub-configs, e.g. ("agent.vae",)."""
        saved = self.saved_config(step)
        diff = config_differences(saved, self.config)
        if only is not None:
            diff = [d for d in diff if any(d == o or d.startswith(o + ".") or o.startswith(d + ".") for o in only)]
        if diff:
            raise CheckpointConfigError(os.path.join(self.directory, str(step)), diff,
                                        describe_differences(saved, self.config, diff))

    def restore(self, template: Any, step: int, only: Optional[Sequence[str]] = None) -> Any:
        """The state saved at `step`, with the structure, dtypes and shardings of `template` (arrays,
        or jax.ShapeDtypeStructs: `mindjax.train.restore.abstract_state`); the config is checked
        first, `only` as in `check_config`."""
        self.check_config(step, only)
        restored = self.manager.restore(step, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(_abstract(template))))["state"]
        return _from_savable(restored, template)

    def restore_latest(self, template: Any, name: str = "") -> tuple[Any, Optional[int]]:
        """(state, step) of the newest intact checkpoint, or (template, None) when there is none yet.

        A damaged step (a file missing, truncated or changed since it was saved, or one orbax cannot
        read) is passed over for the newest intact one before it; once one is restored, the damaged
        newer ones are moved aside (to `<step>.damaged`, so that the steps saved from here on take
        their place) and a line on stderr names each (`name`: the stage), the files and the step
        resumed from. CheckpointDamagedError when every step is damaged: nothing is moved then."""
        damaged = []
        for step in reversed(self.all_steps()):
            problems = self.damaged_files(step)
            if not problems:
                try:
                    state = self.restore(template, step)
                except CheckpointConfigError:
                    raise
                except Exception as e:  # damage the file table cannot see (a step saved without one)
                    problems = [f"unreadable: {type(e).__name__}: {str(e).splitlines()[0][:200] if str(e) else ''}"]
                else:
                    for bad, what in damaged:
                        aside = _move_aside(self.step_dir(bad))
                        print(f"mindjax: {name + ' ' if name else ''}checkpoint at step {bad} is damaged "
                              f"({_listed(what)}): moved aside to {aside}; resuming from step {step}",
                              file=sys.stderr)
                    if damaged:  # the manager's view of the steps is of the folders before the move
                        self.manager.reload()
                    return state, step
            damaged.append((step, problems))
        if damaged:
            raise CheckpointDamagedError(self.directory, damaged)
        return template, None

    def close(self) -> None:
        self.manager.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
