"""Frozen inputs computed once: what a stage reads through frozen models at the dataset's fixed
expert poses, for every question of a split, before the stage's first update.

The expert poses and the frozen parameters do not change during a stage, so a stage that renders
expert frames and encodes them with frozen models (qa: the last five frames through the frozen
perception CNN; bc: every pose of the path through perception and, for MIND, the VAE; imagery:
every pose through the VAE) declares two functions on its `Stage`:

    cache_poses(ctx, n_actions (Q,) numpy) -> (Q, K) int   the pose indices it reads (-1: none)
    frozen_frames(ctx, params, rgb (..., S, S, 3)) -> pytree of (..., ...) per-frame outputs

`build_cache` renders each needed pose once (in fixed chunks of poses, one compilation), runs
`frozen_frames` on it and keeps the outputs compactly, one row per pose; `StageData` then hands a
batch its questions' rows as `batch["cache"]` = {leaf: (B, K, ...)} (zeros where the index is -1),
and `prepare` reads them instead of rendering and encoding again. The update is the same function
of the same numbers either way (a test checks that the trained parameters agree to float
tolerance); `StageConfig.cache=False` turns it off. The cache lives in memory, keyed by the stage,
its context, the split, the dataset's manifest hash and the frozen parameters' hash, and is reused
by later stages of the process only under the same key.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.data.storage import SCENE_FIELDS
from mindjax.scenes.arrays import SceneArrays
from mindjax.sim.camera import render
from mindjax.train.checkpoint import params_sha256

CHUNK = 256  # poses per call of the jitted render + frozen_frames


@functools.lru_cache(maxsize=16)
def _jitted(stage, ctx):
    def frames(frozen, scene, poses):
        rgb = jax.vmap(lambda s, p: render(s, p, ctx.camera))(scene, poses).rgb
        return stage.frozen_frames(ctx, frozen, rgb)

    return jax.jit(frames)


class FrozenCache:
    """Per-pose rows of a stage's frozen outputs over one split: `rows` {leaf: (P + 1, ...)} (the
    last row zeros) and `table` (n_pool, K) int row indices (P where the pose is not read)."""

    def __init__(self, rows: dict, table: np.ndarray, key: tuple):
        self.rows, self.table, self.key = rows, table, key

    def gather(self, idx: np.ndarray) -> dict:
        """{leaf: (B, K, ...)} for pool question indices idx (B,)."""
        r = self.table[np.asarray(idx)]
        return jax.tree.map(lambda a: jnp.asarray(a[r]), self.rows)

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in jax.tree.leaves(self.rows)))


_BUILT: dict = {}  # key -> FrozenCache, the latest one only (a cache can be hundreds of MB)


def build_cache(stage, ctx, frozen: dict, data, progress: bool = False) -> FrozenCache:
    """The FrozenCache of `stage` over `data`'s split (a StageData): every pose its selected
    questions need, rendered once and passed through `stage.frozen_frames` with `frozen`."""
    split = data.loader.split
    key = (stage, ctx, data.split_name, data.dataset_fingerprint, params_sha256(jax.device_get(frozen)))
    if key in _BUILT:
        return _BUILT[key]
    q = split.questions
    n_pool = len(q["house"])
    poses_idx = np.asarray(stage.cache_poses(ctx, q["n_actions"].astype(np.int64)), np.int64)  # (n_pool, K)
    keep = np.zeros(n_pool, bool)
    keep[np.asarray(data.loader.indices)] = True
    need = (poses_idx >= 0) & keep[:, None]
    qi, ki = np.nonzero(need)
    P = len(qi)
    table = np.full(poses_idx.shape, P, np.int64)
    table[qi, ki] = np.arange(P)
    fn = _jitted(stage, ctx)
    sc = split.scenes
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=P, desc=f"{stage.name}: frozen inputs of {data.split_name}", unit="frame")
    rows = None
    for i in range(0, P, CHUNK):
        sel = np.arange(i, min(i + CHUNK, P))
        pad = np.resize(sel, CHUNK)
        house = q["house"][qi[pad]]
        scene = SceneArrays(**{f: jnp.asarray(sc[f][house]) for f in SCENE_FIELDS})
        pose = jnp.asarray(q["expert_poses"][qi[pad], poses_idx[qi[pad], ki[pad]]])
        out = jax.device_get(fn(frozen, scene, pose))
        if rows is None:
            rows = jax.tree.map(lambda r: np.zeros((P + 1,) + r.shape[1:], r.dtype), out)
        jax.tree.map(lambda o, r: o.__setitem__(sel, r[:len(sel)]), rows, out)
        if bar is not None:
            bar.update(len(sel))
    if bar is not None:
        bar.close()
    if rows is None:  # nothing to read (every question masked out)
        rows = {}
    cache = FrozenCache(rows, table, key)
    _BUILT.clear()
    _BUILT[key] = cache
    return cache


def last_poses(n: np.ndarray, k: int) -> np.ndarray:
    """(Q, k) the pose indices n-k .. n-1 of paths of n actions (-1 before the path's start)."""
    idx = np.asarray(n)[:, None] - k + np.arange(k)[None]
    return np.where(idx >= 0, idx, -1)


def path_poses(n: np.ndarray, length: int) -> np.ndarray:
    """(Q, length) every pose index 0 .. n of paths of n actions (-1 after the path's end)."""
    t = np.arange(length)[None]
    return np.where(t <= np.asarray(n)[:, None], t, -1)
