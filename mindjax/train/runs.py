"""Run folders: a fresh one for every run, and for training stages (`RunDir`) the resolved
config, metrics JSONL, checkpoints and summary.json.

    <run>/config.json      the run's agent config and dataset fingerprint (written once)
    <run>/config-<stage>.json  the resolved config of each stage as last run
    <run>/metrics.jsonl    one JSON object per log step: {"stage", "step", <metric>: number, ...}
    <run>/checkpoints/     orbax CheckpointManager (see mindjax.train.checkpoint.Checkpoints)
    <run>/summary.json     written when a stage ends: final step, final losses, wall time, params_sha256

A run never overwrites another run: every run (a training run, an experiment, the quickstart, the
demo) writes into a folder of its own, made by `fresh_run_dir`. `RunDir.open(path, config)`:
  - a missing or empty folder becomes a new run (`fresh_run_dir`);
  - a folder holding a run with the same config is the same run, started again: it is resumed
    (`resumed` is True), so that the same command continues after a crash or a SIGKILL;
  - a folder holding a run with another config, or anything that is not a run, is refused.
One process writes a run folder at a time: `RunDir.open` takes the platform's advisory lock on
`<run>/.lock` (released by `close`, or by the OS when the process ends, even a killed one) and
refuses a second process with RunLockedError naming the holder's process id.
Non-finite metric values are written as null (strict JSON), never as NaN.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import math
import os
import tempfile
import time
from typing import Any, Mapping, Optional

import jax
import numpy as np

from mindjax.data.storage import MANIFEST
from mindjax.train.checkpoint import (
    CheckpointConfigError, Checkpoints, describe_differences, _normalised, config_differences, params_sha256,
)

CONFIG = "config.json"
METRICS = "metrics.jsonl"
SUMMARY = "summary.json"
CHECKPOINTS = "checkpoints"
LOCK = ".lock"


class RunLockedError(RuntimeError):
    """Another process is writing the run folder."""


_HELD: dict[str, list] = {}  # run folder -> [fd, holders in this process]: the lock is re-entrant within a process


def _lock(path: str) -> None:
    if path in _HELD:
        _HELD[path][1] += 1
        return
    fd = os.open(os.path.join(path, LOCK), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
        os.close(fd)
        raise RunLockedError(f"run folder {path!r} is being written by another mindjax process (pid {holder}); "
                             f"wait for it to end, or train into another run folder") from None
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    _HELD[path] = [fd, 1]


def _unlock(path: str) -> None:
    held = _HELD.get(path)
    if held is None:
        return
    held[1] -= 1
    if held[1] == 0:
        fcntl.flock(held[0], fcntl.LOCK_UN)
        os.close(held[0])
        del _HELD[path]


def dataset_fingerprint(ds) -> str:
    """The sha256 of a dataset's manifest (mindjax.data.storage.Dataset): what a run folder and a
    cache of frozen inputs record of the dataset they were made from."""
    with open(os.path.join(ds.path, MANIFEST), "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def _json_value(v: Any) -> Any:
    """A metric as a JSON value: arrays of one element -> numbers, arrays -> lists, NaN/inf -> None."""
    if isinstance(v, (str, bool)) or v is None:
        return v
    if isinstance(v, Mapping):
        return {str(k): _json_value(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_value(x) for x in v]
    a = np.asarray(jax.device_get(v))
    if a.dtype == bool:
        return a.tolist()
    if a.ndim:
        return [_json_value(x) for x in a.tolist()]
    x = a.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_json_atomic(path: str, obj: Any) -> None:
    folder = os.path.dirname(path)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=".json")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=2, sort_keys=True, allow_nan=False)
        f.write("\n")
    os.replace(tmp, path)


def _busy(path: str) -> bool:
    return os.path.exists(path) and (not os.path.isdir(path) or bool(set(os.listdir(path)) - {LOCK}))


def fresh_run_dir(path: str, explicit: bool) -> str:
    """Create and return a new, empty run folder.

    With an explicit path, that folder must not exist yet or be empty (an error
    otherwise: nothing on disk is overwritten). With a default path, a busy
    folder is left alone and `<path>-2`, `<path>-3`, ... is used instead.
    """
    if explicit:
        if _busy(path):
            raise FileExistsError(f"run folder {path!r} already exists and is not empty; choose another --out")
        os.makedirs(path, exist_ok=True)
        return path
    candidate, n = path, 1
    while _busy(candidate):
        n += 1
        candidate = f"{path}-{n}"
    os.makedirs(candidate, exist_ok=True)
    return candidate


class RunDir:
    def __init__(self, path: str, config: dict, resumed: bool):
        self.path = path
        self.config = config  # JSON-normalised
        self.resumed = resumed
        self._t0 = time.monotonic()
        self._closed = False

    @classmethod
    def open(cls, path: str, config: Any) -> "RunDir":
        """A new run at `path`, or the run already there if its config equals `config` (see module doc)."""
        path = os.path.abspath(path)
        cfg = _normalised(config)
        cfg_path = os.path.join(path, CONFIG)
        if not os.path.isfile(cfg_path):
            fresh_run_dir(path, explicit=True)  # refuses a busy folder that is not a run
        _lock(path)
        try:
            if os.path.isfile(cfg_path):
                with open(cfg_path) as f:
                    saved = json.load(f)
                diff = config_differences(saved, cfg)
                if diff:
                    detail = describe_differences(saved, cfg, diff, labels=("the run there", "this command"))
                    raise CheckpointConfigError(path, diff, detail, what="the run folder")
                return cls(path, cfg, resumed=True)
            write_json_atomic(cfg_path, cfg)
            return cls(path, cfg, resumed=False)
        except BaseException:
            _unlock(path)
            raise

    def close(self) -> None:
        """Release the run folder's lock (once per `open`)."""
        if not self._closed:
            self._closed = True
            _unlock(self.path)

    # ------------------------------------------------------------------ files
    @property
    def metrics_path(self) -> str:
        return os.path.join(self.path, METRICS)

    @property
    def summary_path(self) -> str:
        return os.path.join(self.path, SUMMARY)

    @property
    def checkpoint_dir(self) -> str:
        return os.path.join(self.path, CHECKPOINTS)

    def checkpoints(self, max_to_keep: Optional[int] = 3, save_interval_steps: int = 1) -> Checkpoints:
        """The run's CheckpointManager, carrying the run's config."""
        return Checkpoints(self.checkpoint_dir, self.config, max_to_keep=max_to_keep,
                           save_interval_steps=save_interval_steps)

    # ------------------------------------------------------------------ metrics
    def log(self, step: int, metrics: Mapping[str, Any], stage: Optional[str] = None) -> dict:
        """Append one line to metrics.jsonl (flushed and fsynced); returns the record written."""
        record = {"step": int(step)}
        if stage is not None:
            record["stage"] = stage
        for k, v in metrics.items():
            if k in record:
                raise ValueError(f"RunDir.log: metric name {k!r} is reserved")
            record[str(k)] = _json_value(v)
        line = json.dumps(record, sort_keys=True, allow_nan=False)
        with open(self.metrics_path, "a") as f:
            f.write(line + "\n")
            f.flush()
            os.fsync(f.fileno())
        return record

    def read_metrics(self, stage: Optional[str] = None) -> list[dict]:
        if not os.path.exists(self.metrics_path):
            return []
        out = []
        with open(self.metrics_path) as f:
            for line in f:
                if not line.strip():
                    continue
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:  # a line cut short by a kill
                    continue
                if stage is None or rec.get("stage") == stage:
                    out.append(rec)
        return out

    def truncate_metrics(self, after_step: Optional[int], stage: Optional[str] = None) -> None:
        """On resume from a checkpoint at `after_step`: drop the lines (of `stage`, or all) logged
        after it, and any torn line, so the file reads as if the run had never been interrupted.
        after_step=None (no checkpoint yet) drops every line of the stage."""
        if not os.path.exists(self.metrics_path):
            return
        keep = []
        for rec in self.read_metrics():
            mine = stage is None or rec.get("stage") == stage
            if mine and (after_step is None or rec["step"] > after_step):
                continue
            keep.append(json.dumps(rec, sort_keys=True, allow_nan=False))
        fd, tmp = tempfile.mkstemp(dir=self.path, prefix=".tmp-", suffix=".jsonl")
        with os.fdopen(fd, "w") as f:
            f.write("".join(line + "\n" for line in keep))
        os.replace(tmp, self.metrics_path)

    # ------------------------------------------------------------------ summary
    def wall_time(self) -> float:
        """Seconds since this RunDir was opened (this process's share of the run)."""
        return time.monotonic() - self._t0

    def write_summary(self, stage: str, final_step: int, final_losses: Mapping[str, Any], params: Any,
                      wall_time_s: Optional[float] = None, **extra: Any) -> dict:
        """Write (or update, one entry per stage) summary.json; returns this stage's entry."""
        entry = {
            "final_step": int(final_step),
            "final_losses": {str(k): _json_value(v) for k, v in final_losses.items()},
            "wall_time_s": float(self.wall_time() if wall_time_s is None else wall_time_s),
            "params_sha256": params_sha256(params),
            "resumed": self.resumed,
        }
        entry.update({str(k): _json_value(v) for k, v in extra.items()})
        summary = self.read_summary()
        summary[stage] = entry
        write_json_atomic(self.summary_path, summary)
        return entry

    def read_summary(self) -> dict:
        if not os.path.exists(self.summary_path):
            return {}
        with open(self.summary_path) as f:
            return json.load(f)
