"""Experiment tracking: metric writers beside the run's metrics.jsonl, as train_stage callbacks.

    with open_trackers("tensorboard,wandb", "runs/r1", "bc", step0=0, config=cfg_dict) as track:
        train_stage(built, callbacks=[track])        # track(step, metrics) at every logged step
        track.image("mental_images", png_array, step)
        track.gif("episode", "runs/r1/pictures/bc/episode_q0.gif", step)

`train_stage(..., callbacks=[fn])` calls `fn(step, metrics)` at every logged step, in the style of
Brax's `progress_fn`: `metrics` is the logged dict (the loss terms, gradient norm, throughput and,
on validation steps, the val score), each a Python float. A tracker is such a callback.

The writers (`--log jsonl,tensorboard,wandb`):
- jsonl: RUN/metrics.jsonl, always written by the loop, since resuming a run reads it back.
- tensorboard: tensorboardX's SummaryWriter into RUN/tensorboard/<stage>/, tags "<stage>/<metric>".
  tensorboardX writes TensorBoard's event files with neither TensorFlow nor PyTorch installed
  (clu's writers need TensorFlow), and TensorBoard's own reader reads them back. On resume the
  writer purges the events past the resumed step, as metrics.jsonl is truncated there.
- wandb: W&B's own client, one W&B run per run folder (its id derived from the folder, resumed by
  each stage's command); each stage's metrics under "<stage>/", plotted against "<stage>/step".
  `WANDB_MODE=offline` keeps it on disk (RUN/wandb/), to sync later with `wandb sync`.
Both are optional extras: `pip install 'mindjax[track]'`.
"""

from __future__ import annotations

import hashlib
import os
from typing import Callable, Mapping, Optional, Sequence

import numpy as np

TRACKERS = ("jsonl", "tensorboard", "wandb")
# the import each writer needs, for a message naming the missing package
_MODULES = {"tensorboard": "tensorboardX", "wandb": "wandb"}

Callback = Callable[[int, Mapping[str, float]], None]


def parse_trackers(spec: str | Sequence[str] | None) -> tuple[str, ...]:
    """The writer names of `--log` ("jsonl,tensorboard"), checked: an unknown name or a writer whose
    package is missing is refused, naming it, before anything runs."""
    names = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else (spec or ())) if s.strip()]
    unknown = [n for n in names if n not in TRACKERS]
    if unknown:
        raise ValueError(f"--log: unknown writer(s) {unknown}; writers: {', '.join(TRACKERS)}")
    for n in names:
        if n in _MODULES:
            try:
                __import__(_MODULES[n])
            except ImportError:
                raise ValueError(f"--log {n}: needs the package {_MODULES[n]!r}: pip install 'mindjax[track]'") from None
    return tuple(dict.fromkeys(["jsonl", *names]))


def scalars(metrics: Mapping) -> dict[str, float]:
    """The entries of a logged metrics dict that are finite-or-not real scalars, as floats."""
    out = {}
    for k, v in metrics.items():
        if isinstance(v, (bool, np.bool_)) or np.ndim(v) != 0:
            continue
        try:
            out[str(k)] = float(v)
        except (TypeError, ValueError):
            continue
    return out


class _TensorBoard:
    def __init__(self, run: str, stage: str, step0: int):
        from tensorboardX import SummaryWriter

        self.stage, self.logdir = stage, os.path.join(run, "tensorboard", stage)
        # purge_step: a resumed stage rewrites its events from the resumed step on, not beside the old ones
        self.writer = SummaryWriter(self.logdir, purge_step=step0 if step0 > 0 else None, flush_secs=10)

    def scalars(self, step: int, values: dict[str, float]):
        for k, v in values.items():
            self.writer.add_scalar(f"{self.stage}/{k}", v, global_step=step)

    def image(self, tag: str, image: np.ndarray, step: int):
        self.writer.add_image(f"{self.stage}/{tag}", image, global_step=step, dataformats="HWC")

    def gif(self, tag: str, path: str, step: int):
        from tensorboardX.proto.summary_pb2 import Summary

        import imageio.v3 as iio

        first = iio.imread(path, index=0)
        with open(path, "rb") as f:  # TensorBoard's image panel shows an animated GIF as it is
            image = Summary.Image(height=first.shape[0], width=first.shape[1], colorspace=3,
                                  encoded_image_string=f.read())
        # the call tensorboardX's own add_video makes; add_video itself needs moviepy to encode the GIF
        self.writer._get_file_writer().add_summary(
            Summary(value=[Summary.Value(tag=f"{self.stage}/{tag}", image=image)]), global_step=step)

    def close(self):
        self.writer.close()


class _Wandb:
    def __init__(self, run: str, stage: str, step0: int, config: Optional[dict]):
        import wandb

        self.wandb, self.stage = wandb, stage
        path = os.path.abspath(run)
        self.run = wandb.init(project=os.environ.get("WANDB_PROJECT", "mindjax"), dir=path,
                              id=hashlib.sha256(path.encode()).hexdigest()[:16], name=os.path.basename(path),
                              resume="allow", config=config or {}, reinit="create_new")
        self.run.define_metric(f"{stage}/step")
        self.run.define_metric(f"{stage}/*", step_metric=f"{stage}/step")

    def scalars(self, step: int, values: dict[str, float]):
        self.run.log({f"{self.stage}/step": step, **{f"{self.stage}/{k}": v for k, v in values.items()}})

    def image(self, tag: str, image: np.ndarray, step: int):
        self.run.log({f"{self.stage}/step": step, f"{self.stage}/{tag}": self.wandb.Image(image)})

    def gif(self, tag: str, path: str, step: int):
        self.run.log({f"{self.stage}/step": step, f"{self.stage}/{tag}": self.wandb.Video(path, format="gif")})

    def close(self):
        self.run.finish()


class Trackers:
    """The writers of one stage of one run: a train_stage callback (`track(step, metrics)`), with
    `image` and `gif` for pictures; close it (or use it as a context manager)."""

    def __init__(self, names: Sequence[str], run: str, stage: str, step0: int = 0, config: Optional[dict] = None):
        self.names = parse_trackers(names)
        self.writers = []
        try:
            if "tensorboard" in self.names:
                self.writers.append(_TensorBoard(run, stage, step0))
            if "wandb" in self.names:
                self.writers.append(_Wandb(run, stage, step0, config))
        except BaseException:
            self.close()
            raise

    @property
    def active(self) -> bool:
        """Whether anything beyond metrics.jsonl is written."""
        return bool(self.writers)

    def __call__(self, step: int, metrics: Mapping) -> None:
        values = scalars(metrics)
        for w in self.writers:
            w.scalars(int(step), values)

    def image(self, tag: str, image, step: int) -> None:
        """An (H, W, 3) uint8 picture, e.g. the mental-image grid read from its PNG."""
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[-1] not in (3, 4) or image.dtype != np.uint8:
            raise ValueError(f"image {tag!r}: expects an (H, W, 3|4) uint8 array, got {image.dtype}{image.shape}")
        for w in self.writers:
            w.image(tag, image[..., :3], int(step))

    def gif(self, tag: str, path: str, step: int) -> None:
        """An episode GIF written by mindjax.viz, as an animation."""
        for w in self.writers:
            w.gif(tag, path, int(step))

    def close(self) -> None:
        while self.writers:
            self.writers.pop().close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_trackers(names, run: str, stage: str, step0: int = 0, config: Optional[dict] = None) -> Trackers:
    """The writers `names` (`--log`'s list) for `stage` of run folder `run`, resumed at `step0`."""
    return Trackers(names, run, stage, step0, config)


__all__ = ["TRACKERS", "Callback", "Trackers", "open_trackers", "parse_trackers", "scalars"]
