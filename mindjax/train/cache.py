"""Frozen inputs computed once: what a stage reads through frozen models at the dataset's fixed
expert poses, for every question of a split, before the stage's first update.

The expert poses and the frozen parameters do not change during a stage, so a stage that renders
expert frames and encodes them with frozen models (qa: the last five frames through the frozen
perception CNN; bc: every pose of the path through perception and, for MIND, the VAE; imagery:
every pose through the VAE) declares two functions on its `Stage`:

    cache_poses(ctx, n_actions (Q,), recovery (Q,) bool) -> (Q, K) int   the pose indices it reads (-1: none)
    frozen_frames(ctx, params, view (..., S, S, C)) -> pytree of (..., ...) per-frame outputs

(`view` is what the agent sees of the frame, `Agent.view`: RGB, and depth with
`perception.depth_input`.) `build_cache` renders each needed pose once (in fixed chunks of poses,
one compilation), runs `frozen_frames` on it and keeps the outputs compactly, one row per pose;
`BatchSampler` then hands a batch its questions' rows as `batch.cache` = {leaf: (B, K, ...)} (zeros where the index is -1),
and `prepare` reads them instead of rendering and encoding again. The update is the same function
of the same numbers either way (a test checks that the trained parameters agree to float
tolerance); `StageConfig.cache=False` turns it off. The cache lives in memory, keyed by what its
rows are a function of: the pose choice and frame function (`cache_poses`, `frozen_frames`; dagger
shares bc's), the agent's config but its navigator and the navigator's question encoder (no frame
function reads them, so navigators that differ only there share one cache), camera, split, questions, the dataset's manifest hash and the hash of the
frozen parameters the frames read (`Stage.cache_reads`); a later stage of the process reuses it
only under the same key.

On disk (`mindjax train --cache-dir DIR`, `run_stage(cache_dir=...)`), a cache is one `.npz` file in
DIR named by the stage, the split and a hash of its key. The file carries its key in full and a
sha256 of its contents; it is read only when both match what the stage would build. A file that
cannot be read, whose contents do not match their sha256, or whose key is another's (a foreign file
under this name) is refused with a message naming the file and the reason, moved aside to
`NAME.rejected` (never deleted), and the cache is built again and written anew. Nothing in the
file is trusted without the check: a match means the same stage, models, camera, dataset, split,
questions and frozen parameters, so the same numbers.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.data.storage import SCENE_FIELDS
from mindjax.scenes.arrays import SceneArrays
from mindjax.sim.camera import render
from mindjax.train.checkpoint import params_sha256

CHUNK = 256  # poses per call of the jitted render + frozen_frames
FORMAT = 1  # version of the on-disk layout (bumped when it, or what a row holds, changes)


@functools.lru_cache(maxsize=16)
def _jitted(stage, ctx):
    def frames(frozen, scene, poses):
        frame = jax.vmap(lambda s, p: render(s, p, ctx.camera))(scene, poses)
        return stage.frozen_frames(ctx, frozen, ctx.agent.view(frame))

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


class CacheFileError(ValueError):
    """A cache file that is refused: unreadable, damaged, or another key's."""


# the agent's sub-configs no `frozen_frames` or `cache_poses` reads: a cache does not depend on them
NOT_READ = ("navigator", "question")


def frames_config(agent_config) -> dict:
    """The part of an agent config (an AgentConfig) that a cache's rows depend on, as JSON."""
    from mindjax.train.checkpoint import config_to_dict

    return {k: v for k, v in config_to_dict(agent_config).items() if k not in NOT_READ}


def disk_key(stage, ctx, data, frozen_sha: str) -> dict:
    """Everything a cache's numbers depend on, as JSON: the key its file must carry."""
    from mindjax.train.checkpoint import config_to_dict

    return {"format": FORMAT, "stage": stage.name, "agent": frames_config(ctx.agent.config),
            "camera": config_to_dict(ctx.camera), "path_length": int(ctx.path_length),
            "split": data.split_name, "dataset_fingerprint": data.dataset_fingerprint,
            "questions_sha256": _questions_sha(data), "frozen_params_sha256": frozen_sha}


def _questions_sha(data) -> str:
    """sha256 of the question indices `data` (a BatchSampler) trains on."""
    return hashlib.sha256(np.ascontiguousarray(np.asarray(data.loader.indices, np.int64)).tobytes()).hexdigest()


def cache_path(directory: str, key: dict) -> str:
    h = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return os.path.join(directory, f"{key['stage']}-{key['split']}-{h}.npz")


def _contents_sha(rows: dict, table: np.ndarray) -> str:
    h = hashlib.sha256()
    for name, a in [("table", table)] + sorted(rows.items()):
        a = np.ascontiguousarray(a)
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_cache_file(path: str, cache: FrozenCache, key: dict) -> None:
    """Write `cache` with its key and contents' sha256 to `path`, atomically."""
    header = {"key": key, "rows": sorted(cache.rows), "sha256": _contents_sha(cache.rows, cache.table)}
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "wb") as f:
        np.savez(f, header=np.array(json.dumps(header, sort_keys=True)), table=cache.table,
                 **{f"row_{k}": v for k, v in cache.rows.items()})
    os.replace(tmp, path)


def load_cache_file(path: str, key: dict) -> FrozenCache:
    """The FrozenCache in `path`, after checking its key is `key` and its contents their sha256;
    CacheFileError (naming the file and what is wrong) otherwise."""
    try:
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(str(z["header"][()]))
            table = z["table"]
            rows = {k: z[f"row_{k}"] for k in header["rows"]}
    except Exception as e:  # a truncated or overwritten file fails in zipfile, numpy or json
        raise CacheFileError(f"frozen-input cache {path!r} cannot be read ({type(e).__name__}: {e})") from None
    if header.get("key") != key:
        theirs = header.get("key") if isinstance(header.get("key"), dict) else {}
        diff = sorted(k for k in set(key) | set(theirs) if key.get(k) != theirs.get(k))
        raise CacheFileError(f"frozen-input cache {path!r} was built for another key (differs in: {', '.join(diff)})")
    if _contents_sha(rows, table) != header.get("sha256"):
        raise CacheFileError(f"frozen-input cache {path!r} is damaged: its contents do not match their sha256")
    return FrozenCache(rows, table, None)


def _set_aside(path: str) -> str:
    dest, n = f"{path}.rejected", 1
    while os.path.exists(dest):
        dest, n = f"{path}.rejected-{n}", n + 1
    os.replace(path, dest)
    return dest


def build_cache(stage, ctx, frozen: dict, data, progress: bool = False, directory: str | None = None) -> FrozenCache:
    """The FrozenCache of `stage` over `data`'s split (a BatchSampler): every pose its selected
    questions need, rendered once and passed through `stage.frozen_frames` with `frozen`. With
    `directory`, read from (after checking) and written to a file there (see the module docstring)."""
    reads = tuple(frozen) if stage.cache_reads is None else tuple(m for m in stage.cache_reads if m in frozen)
    frozen_sha = params_sha256(jax.device_get({m: frozen[m] for m in reads}))
    # what the rows are a function of, not which stage asks: two stages with the same pose choice
    # and frame function (bc, then dagger, which trains on bc's segments too) share one cache
    key = (stage.cache_poses, stage.frozen_frames, json.dumps(frames_config(ctx.agent.config), sort_keys=True), ctx.camera, ctx.path_length, data.split_name,
           data.dataset_fingerprint, _questions_sha(data), frozen_sha)
    if key in _BUILT:
        return _BUILT[key]
    path = None
    if directory is not None:
        dkey = disk_key(stage, ctx, data, frozen_sha)
        path = cache_path(directory, dkey)
        if os.path.exists(path):
            try:
                cache = load_cache_file(path, dkey)
                cache.key = key
                _remember(cache)
                return cache
            except CacheFileError as e:
                print(f"warning: {e}; refused, moved to {_set_aside(path)!r}, building it again", file=sys.stderr)
    cache = _build(stage, ctx, frozen, data, key, progress)
    if path is not None:
        save_cache_file(path, cache, dkey)
    _remember(cache)
    return cache


def _remember(cache: FrozenCache) -> None:
    _BUILT.clear()
    _BUILT[cache.key] = cache


def _build(stage, ctx, frozen, data, key, progress) -> FrozenCache:
    split = data.loader.split
    q = split.questions
    n_pool = len(q["house"])
    poses_idx = np.asarray(stage.cache_poses(ctx, q["n_actions"].astype(np.int64), q["recovers"] >= 0),
                           np.int64)  # (n_pool, K)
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
    return FrozenCache(rows, table, key)


def path_poses(ctx, n: np.ndarray, recovery=None) -> np.ndarray:
    """(Q, L + 1) every pose index 0 .. n of paths of n actions, L = the dataset's longest path
    (ctx.path_length; -1 after the path's end): the `cache_poses` of stages that read a whole path."""
    t = np.arange(ctx.path_length + 1)[None]
    return np.where(t <= np.asarray(n)[:, None], t, -1)
