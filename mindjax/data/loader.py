"""Training batches: fixed-shape, padded JAX arrays with deterministic shuffling from a key.

    loader = Loader(load_dataset(DIR), "train", batch_size=32)
    for batch in loader.epoch(jax.random.key(0)):
        train_step(state, batch)          # a Batch pytree; every field has a static shape

All Python work (gathering, padding) happens here, outside jit: a Batch holds
the houses as a batched SceneArrays, the question tokens with a mask, the
answers, the expert actions and poses with masks, the spawns at T-10/30/50
with their d_0, and a `valid` mask (the last batch of an epoch is padded to
`batch_size` by repeating questions, with valid == False there).
"""

from __future__ import annotations

from typing import Iterator, Optional

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from mindjax.data import targets
from mindjax.data.storage import SCENE_FIELDS, Dataset
from mindjax.scenes.arrays import SceneArrays


@flax.struct.dataclass
class Batch:
    scene: SceneArrays  # (B, ...) the house of each question
    tokens: jax.Array  # (B, Lq) int32
    token_mask: jax.Array  # (B, Lq) bool
    question_type: jax.Array  # (B,) int32
    answer: jax.Array  # (B,) int32 into ANSWER_VOCAB
    target_pose: jax.Array  # (B, 3)
    start_pose: jax.Array  # (B, 3)
    actions: jax.Array  # (B, L) int32, padded with 0 (masked)
    action_mask: jax.Array  # (B, L) bool
    poses: jax.Array  # (B, L + 1, 3) expert poses; poses[:, t] is the pose action t is taken from
    pose_mask: jax.Array  # (B, L + 1) bool
    spawn_pose: jax.Array  # (B, 3, 3) at T-10, T-30, T-50
    spawn_valid: jax.Array  # (B, 3) bool
    spawn_d0: jax.Array  # (B, 3) geodesic distance from the spawn to the target
    valid: jax.Array  # (B,) bool: a real question (False on padding)
    index: jax.Array  # (B,) int32 question index within the split's pool
    recovery: jax.Array  # (B,) bool: the row is a recovery demonstration (mindjax.data.storage), not a question's own
    # (B, G, G) float32 the geodesic distance field to each target, when the loader was asked for
    # them (`target_fields=True`, mindjax.data.targets); otherwise the rollout solves them
    target_distance: Optional[jax.Array] = None


class Loader:
    def __init__(self, dataset: Dataset, split: str, batch_size: int, drop_last: bool = False,
                 target_fields: bool = False, progress: bool = False):
        """`target_fields`: batches carry `target_distance`, their targets' distance fields (each
        solved the first time a batch holds its target, once per split and process: a progress bar
        if `progress` and many are solved at once)."""
        if not isinstance(batch_size, int) or batch_size <= 0:
            raise ValueError(f"batch_size must be a positive integer (got {batch_size!r})")
        self.split = dataset[split]
        self.target_fields, self.progress = bool(target_fields), progress
        self.batch_size = batch_size
        self.drop_last = drop_last
        self.indices = np.flatnonzero(self.split.selected).astype(np.int32)
        if len(self.indices) == 0:
            raise ValueError(f"split {split!r} of {dataset.path} has no questions")

    def __len__(self) -> int:
        n, b = len(self.indices), self.batch_size
        return n // b if self.drop_last else -(-n // b)

    def order(self, key: jax.Array) -> np.ndarray:
        """The epoch's question order: a permutation drawn from `key` (the same key, the same order)."""
        return self.indices[np.asarray(jax.random.permutation(key, len(self.indices)))]

    def batch(self, idx: np.ndarray, valid: np.ndarray | None = None) -> Batch:
        q, sc = self.split.questions, self.split.scenes
        idx = np.asarray(idx, np.int32)
        valid = np.ones(len(idx), bool) if valid is None else np.asarray(valid, bool)
        house = q["house"][idx]
        scene = SceneArrays(**{f: jnp.asarray(sc[f][house]) for f in SCENE_FIELDS})
        acts = q["actions"][idx].astype(np.int32)
        amask = acts >= 0
        n = q["n_actions"][idx]
        pmask = np.arange(acts.shape[1] + 1)[None] <= n[:, None]
        tok = q["tokens"][idx]
        return Batch(
            scene=scene, tokens=jnp.asarray(tok), token_mask=jnp.asarray(tok != 0),
            question_type=jnp.asarray(q["type"][idx].astype(np.int32)), answer=jnp.asarray(q["answer"][idx]),
            target_pose=jnp.asarray(q["target_pose"][idx]), start_pose=jnp.asarray(q["start_pose"][idx]),
            actions=jnp.asarray(np.where(amask, acts, 0)), action_mask=jnp.asarray(amask),
            poses=jnp.asarray(q["expert_poses"][idx]), pose_mask=jnp.asarray(pmask),
            spawn_pose=jnp.asarray(q["spawn_pose"][idx]), spawn_valid=jnp.asarray(q["spawn_valid"][idx]),
            spawn_d0=jnp.asarray(q["spawn_d0"][idx]), valid=jnp.asarray(valid), index=jnp.asarray(idx),
            recovery=jnp.asarray(q["recovers"][idx] >= 0),
            target_distance=(jnp.asarray(targets.target_fields(self.split, self.progress).gather(idx))
                             if self.target_fields else None),
        )

    def epoch(self, key: jax.Array) -> Iterator[Batch]:
        order = self.order(key)
        b = self.batch_size
        for i in range(len(self)):
            idx = order[i * b:(i + 1) * b]
            valid = np.ones(len(idx), bool)
            if len(idx) < b:
                pad = b - len(idx)
                valid = np.r_[valid, np.zeros(pad, bool)]
                idx = np.r_[idx, np.resize(order, pad)]
            yield self.batch(idx, valid)
