"""A stage's questions as fixed-shape batches: the batch of update s is a function of (seed, s).

    sampler = BatchSampler(dataset, batch_size=16, seed=0)
    batch = sampler.batch_at(step)        # a StageBatch: questions, cached rows, box classes

Epoch e = step // len(sampler) is a permutation drawn from a key of (seed, e), so a run killed at
any point and started again draws the same batches from its last checkpoint on.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.data.loader import Loader
from mindjax.data.storage import Dataset, recovery_rows
from mindjax.models.perception import box_classes
from mindjax.scenes.generator import generate_house
from mindjax.train.runs import dataset_fingerprint
from mindjax.train.stage import StageBatch

# named streams of the seed's key: the batches' own, apart from the parameters' initialisation
# (mindjax.train.loop.INIT_STREAM), and the epoch's draws of questions and of recovery rows
BATCH_STREAM = 7
_QUESTION_DRAW, _RECOVERY_DRAW = 1, 2
# the subset of `questions` is the same for every seed: the few-shot sizes compare seeds on one set
QUESTION_SUBSET_SEED = 12345


class BatchSampler:
    """The split's questions as fixed-shape batches; the batch of update `step` depends only on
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
            subset = np.random.default_rng(QUESTION_SUBSET_SEED).permutation(self.loader.indices)[:questions]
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
        self.key = jax.random.fold_in(jax.random.key(seed), BATCH_STREAM)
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
            rows = np.r_[_draw(self.questions, self.epoch_size - n_rec, jax.random.fold_in(k, _QUESTION_DRAW)),
                         _draw(self.recovery, n_rec, jax.random.fold_in(k, _RECOVERY_DRAW))]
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
