"""Frozen inputs computed once: what a stage reads through frozen models along the dataset's fixed
expert poses, for every question of a split, before the stage's first update.

A stage whose `prepare` reads the expert path's frames through frozen models (the QA model's last
five frames through the frozen perception CNN) declares that part as `Stage.frozen_inputs(ctx,
frozen, batch) -> pytree of (B, ...) arrays`. Neither the poses nor the frozen parameters change
during the stage, so `build_cache` runs it once over the split (fixed chunks, one compilation) and
`StageData` hands each batch its rows as `batch["cache"]`; `prepare` uses them instead of
rendering and encoding again. The update is the same function of the same numbers either way (a
test checks the trained parameters agree to float tolerance); `StageConfig.cache=False` turns it
off. The cache lives in memory, keyed by the stage, its context and the frozen parameters' hash.
"""

from __future__ import annotations

import functools

import jax
import numpy as np

from mindjax.train.checkpoint import params_sha256

CHUNK = 64  # questions per call of the jitted frozen_inputs (one compilation per stage and context)


@functools.lru_cache(maxsize=16)
def _jitted(stage, ctx):
    return jax.jit(lambda frozen, batch: stage.frozen_inputs(ctx, frozen, batch))


_BUILT: dict = {}  # (stage, ctx, split, dataset path, frozen hash) -> the cache, reused within a process


def build_cache(stage, ctx, frozen: dict, data, progress: bool = False):
    """{leaf: (n_pool, ...) numpy array}: `stage.frozen_inputs` for every question of `data`'s split
    (rows of unselected questions stay zero). `data` is a StageData."""
    loader = data.loader
    key = (stage, ctx, data.split_name, data.dataset_path, params_sha256(jax.device_get(frozen)))
    if key in _BUILT:
        return _BUILT[key]
    fn = _jitted(stage, ctx)
    idx_all = np.asarray(data.loader.indices)
    n_pool = len(loader.split.questions["house"])
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=len(idx_all), desc=f"{stage.name} frozen inputs ({data.split_name})", unit="q")
    out = None
    for i in range(0, len(idx_all), CHUNK):
        idx = idx_all[i:i + CHUNK]
        pad = np.r_[idx, np.resize(idx, CHUNK - len(idx))].astype(np.int32)
        valid = np.r_[np.ones(len(idx), bool), np.zeros(CHUNK - len(idx), bool)]
        rows = jax.device_get(fn(frozen, loader.batch(pad, valid)))
        if out is None:
            out = jax.tree.map(lambda r: np.zeros((n_pool,) + r.shape[1:], r.dtype), rows)
        jax.tree.map(lambda o, r: o.__setitem__(idx, r[:len(idx)]), out, rows)
        if bar is not None:
            bar.update(len(idx))
    if bar is not None:
        bar.close()
    _BUILT.clear()  # keep one: a cache can be hundreds of MB
    _BUILT[key] = out
    return out
