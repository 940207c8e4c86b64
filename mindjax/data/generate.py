"""Dataset generation: per house, questions -> target viewpoints -> expert paths -> replay check,
then splits by house, answer balancing and the blindfold report over the whole set.

Each house is processed independently from (dataset seed, house index), so the
work runs in parallel over houses and is resumable: finished houses are kept
in `<out>/.partial/` and skipped when the command is run again; the final
files are assembled from them only once every house is done, so an
interrupted-and-resumed run writes the same bytes as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import os
import pickle
import shutil
from collections import Counter

import numpy as np

from mindjax.data.config import FORMAT_VERSION, DataConfig
from mindjax.data.questions import QUESTION_TYPES, generate_questions
from mindjax.data.vocab import ANSWER_VOCAB, MAX_QUESTION_TOKENS, encode
from mindjax.scenes.arrays import DEFAULT_MAX_BOXES
from mindjax.scenes.generator import generate_house

PARTIAL = ".partial"


def house_seed(seed: int, index: int) -> int:
    return int(seed) * 100_003 + int(index)


def split_of_houses(cfg: DataConfig, seed: int) -> np.ndarray:
    """Split name of every house index (a seeded shuffle cut by split_fractions; each split >= 1 house)."""
    n = cfg.n_houses
    order = np.random.default_rng([int(seed), 1]).permutation(n)
    n_val = max(1, int(round(cfg.split_fractions[1] * n)))
    n_test = max(1, int(round(cfg.split_fractions[2] * n)))
    out = np.empty(n, object)
    out[order[: n - n_val - n_test]] = "train"
    out[order[n - n_val - n_test: n - n_test]] = "val"
    out[order[n - n_test:]] = "test"
    return out


def sample_questions(house, cfg: DataConfig, rng: np.random.Generator):
    """The unambiguous questions of a house, at most cfg.max_per_type of each type (seeded draw)."""
    qs = generate_questions(house)
    if cfg.max_per_type == 0:
        return qs
    keep = []
    for t in QUESTION_TYPES:
        idx = [i for i, q in enumerate(qs) if q.type == t]
        if len(idx) > cfg.max_per_type:
            idx = sorted(rng.choice(idx, cfg.max_per_type, replace=False).tolist())
        keep += idx
    return [qs[i] for i in sorted(keep)]


def env_config(cfg: DataConfig):
    from mindjax.sim.camera import CameraConfig
    from mindjax.sim.env import EnvConfig

    return EnvConfig(camera=CameraConfig(width=cfg.frame_size, height=cfg.frame_size), max_actions=cfg.max_actions)


_DEMO = {}


def demonstrator(cfg: DataConfig):
    """One Demonstrator (jitted functions) per process and config."""
    from mindjax.data.demonstrations import Demonstrator

    key = (cfg.frame_size, cfg.max_actions)
    if key not in _DEMO:
        _DEMO[key] = Demonstrator(env_config(cfg), cfg.max_actions)
    return _DEMO[key]


def _footprint_distance(xy, aabb):
    dx = np.maximum(np.maximum(aabb[0] - xy[:, 0], xy[:, 0] - aabb[3]), 0)
    dy = np.maximum(np.maximum(aabb[1] - xy[:, 1], xy[:, 1] - aabb[4]), 0)
    return np.hypot(dx, dy)


def process_house(cfg: DataConfig, seed: int, index: int) -> dict:
    """Everything the dataset keeps about house `index`: its scene and its surviving questions."""
    demo = demonstrator(cfg)
    hs = house_seed(seed, index)
    house = generate_house(hs, cfg.house_config)
    rng = np.random.default_rng([int(seed), 2, int(index)])
    qs = sample_questions(house, cfg, rng)
    scene = house.to_arrays(DEFAULT_MAX_BOXES)
    free, origin = house.nav_grid()
    cell = house.config.cell_size
    centers = (np.asarray(origin) + (np.argwhere(free) + 0.5) * cell).astype(np.float32)
    turn = np.deg2rad(demo.env.config.physics.turn_deg)
    counts = Counter(candidates=len(qs))

    # -- target viewpoints, one per distinct (referent, subject) ---------------------------------
    wanted = sorted({q.targets for q in qs})
    cand_poses, cand_a, cand_b, owner = [], [], [], []
    for w, tg in enumerate(wanted):
        boxes = [house.objects[o].aabb for o in tg]
        d = np.min([_footprint_distance(centers, b) for b in boxes], axis=0)
        # in the referent's room (the question's), far enough from its walls that the expert's end,
        # within success_radius of the viewpoint, is in it too: not just past a doorway
        x0, y0, x1, y1 = house.rooms[house.objects[tg[0]].room].rect
        inside = np.minimum(np.minimum(centers[:, 0] - x0, x1 - centers[:, 0]),
                            np.minimum(centers[:, 1] - y0, y1 - centers[:, 1])) >= cfg.success_radius
        near = np.flatnonzero((d >= cfg.view_range[0]) & (d <= cfg.view_range[1]) & inside)
        if len(near) > cfg.candidates:
            near = np.sort(rng.choice(near, cfg.candidates, replace=False))
        look = np.mean([[(b[0] + b[3]) / 2, (b[1] + b[4]) / 2] for b in boxes], axis=0)
        for c in centers[near]:
            yaw = np.arctan2(look[1] - c[1], look[0] - c[0])
            yaw = np.round(yaw / turn) * turn
            cand_poses.append([c[0], c[1], yaw])
            cand_a.append(tg[0])
            cand_b.append(tg[1] if len(tg) > 1 else -1)
            owner.append(w)
    view = {}
    if cand_poses:
        frac = demo.visibility(scene, np.asarray(cand_poses, np.float32), cand_a, cand_b)
        need = np.where(np.asarray(cand_b) >= 0, frac.min(1), frac[:, 0])
        owner = np.asarray(owner)
        for w, tg in enumerate(wanted):
            idx = np.flatnonzero(owner == w)
            good = idx[need[idx] >= cfg.target_visible]
            if len(good):
                i = int(good[rng.integers(len(good))])
            elif len(idx) and need[idx].max() >= cfg.min_visible:
                i = int(idx[np.argmax(need[idx])])
            else:
                continue
            view[tg] = (np.asarray(cand_poses[i], np.float32), frac[i])
    kept = [q for q in qs if q.targets in view]
    counts["no_viewpoint"] = len(qs) - len(kept)

    # -- expert demonstrations from random starts, then replay ------------------------------------
    out = {"index": index, "seed": hs, "fingerprint": house.fingerprint(), "n_boxes": house.n_boxes,
           "rooms": [r.type for r in house.rooms], "n_objects": len(house.objects),
           "scene": {f.name: np.asarray(getattr(scene, f.name)) for f in dataclasses.fields(scene)}}
    if not kept:
        out.update(questions=None, counts=dict(counts))
        return out
    n_turns = int(round(360.0 / demo.env.config.physics.turn_deg))
    starts = np.stack([np.r_[centers[rng.integers(len(centers))], (rng.integers(n_turns) - n_turns // 2) * turn]
                       for _ in kept]).astype(np.float32)
    targets = np.stack([view[q.targets][0] for q in kept])
    path = demo.demonstrate(scene, starts, targets)
    a = np.asarray([q.targets[0] for q in kept])
    b = np.asarray([q.targets[1] if len(q.targets) > 1 else -1 for q in kept])
    ok, fvis = _replayed(demo, cfg, scene, path, targets, a, b)
    final = path["poses"][:, -1]
    counts["expert_attempts"] = len(kept)
    counts["expert_failed"] = int((~ok).sum())
    counts["expert_no_path"] = int((~path["stopped"]).sum())
    counts["expert_search_overflow"] = int(path["overflow"].sum())
    sel = np.flatnonzero(ok)
    keep_q = [kept[i] for i in sel]
    L = cfg.max_actions
    out["questions"] = {
        "text": [q.text for q in keep_q],
        "answer_text": [q.answer for q in keep_q],
        "type": np.asarray([q.type_id for q in keep_q], np.int8),
        "tokens": np.stack([encode(q.text) for q in keep_q]).astype(np.int32) if keep_q
        else np.zeros((0, MAX_QUESTION_TOKENS), np.int32),
        "answer": np.asarray([ANSWER_VOCAB.id(q.answer) for q in keep_q], np.int32),
        "referent": np.asarray([q.referent for q in keep_q], np.int32),
        "subject": np.asarray([q.subject for q in keep_q], np.int32),
        "room": np.asarray([q.room for q in keep_q], np.int32),
        "target_pose": targets[sel].astype(np.float32),
        "target_visible": np.stack([view[q.targets][1] for q in keep_q]).astype(np.float32).reshape(-1, 2),
        "start_pose": starts[sel],
        "actions": path["actions"][sel].astype(np.int8).reshape(-1, L),
        "n_actions": path["n_actions"][sel].astype(np.int32),
        "expert_poses": path["poses"][sel].astype(np.float32).reshape(-1, L + 1, 3),
        "final_pose": final[sel].astype(np.float32),
        "final_visible": fvis[sel].astype(np.float32),
        "spawn_pose": path["spawn_pose"][sel].astype(np.float32).reshape(-1, 3, 3),
        "spawn_valid": path["spawn_valid"][sel].astype(bool).reshape(-1, 3),
        "spawn_d0": path["spawn_d0"][sel].astype(np.float32).reshape(-1, 3),
        "d_start": path["d_start"][sel].astype(np.float32),
    }
    if cfg.recovery_demos and split_of_houses(cfg, seed)[index] == "train":
        out["recovery"] = _recovery_demos(demo, cfg, scene, centers, rng, targets[sel], a[sel], b[sel], n_turns, turn)
        counts["recovery_attempts"] = cfg.recovery_demos * len(sel)
        counts["recovery_failed"] = counts["recovery_attempts"] - len(out["recovery"]["recovers"])
    out["counts"] = dict(counts)
    return out


def _replayed(demo, cfg: DataConfig, scene, path: dict, targets, a, b):
    """Which demonstrations stand: the expert stopped, within success_radius of its viewpoint, with
    the referent(s) in view. The poses are where the physics took the agent (the demonstration
    carried the actions out from the start; replaying them again gave bitwise the same poses).
    Returns (ok (N,), the final frames' visibility (N, 2))."""
    final = path["poses"][:, -1]
    fvis = demo.visibility(scene, final, a, b)
    seen = (fvis[:, 0] >= cfg.min_visible) & ((b < 0) | (fvis[:, 1] >= cfg.min_visible))
    near = np.linalg.norm(final[:, :2] - targets[:, :2], axis=1) <= cfg.success_radius
    return path["stopped"] & seen & near, fvis


def _recovery_demos(demo, cfg: DataConfig, scene, centers, rng, targets, a, b, n_turns, turn) -> dict:
    """`cfg.recovery_demos` more expert paths per question to its viewpoint (targets (N, 3)), each
    from a free cell recovery_range m from it with a random heading: the states a navigator reaches
    when it walks past, turns away or stops short (what DART's noise-injected demonstrations show;
    an expert path shows only the states on its own way in), each with the way back and the stop.
    Returns the standing ones: "recovers" (which question, 0 .. N-1) and the path fields of a
    question (mindjax.data.writer._RECOVERY_OWN)."""
    L = cfg.max_actions
    lo, hi = cfg.recovery_range
    owner, starts = [], []
    for i in np.repeat(np.arange(len(targets)), cfg.recovery_demos):
        d = np.linalg.norm(centers - targets[i, :2], axis=1)
        near = np.flatnonzero((d >= lo) & (d <= hi))
        if len(near):
            owner.append(i)
            starts.append(np.r_[centers[near[rng.integers(len(near))]], (rng.integers(n_turns) - n_turns // 2) * turn])
    if not owner:
        from mindjax.data.writer import _RECOVERY_OWN, _empty_questions

        empty = _empty_questions(L)
        return {k: empty[k] for k in ("recovers",) + _RECOVERY_OWN}
    owner, starts = np.asarray(owner), np.asarray(starts, np.float32)
    path = demo.demonstrate(scene, starts, targets[owner])
    ok, fvis = _replayed(demo, cfg, scene, path, targets[owner], a[owner], b[owner])
    k = np.flatnonzero(ok)
    return {"recovers": owner[k].astype(np.int32), "start_pose": starts[k],
            "actions": path["actions"][k].astype(np.int8).reshape(-1, L),
            "n_actions": path["n_actions"][k].astype(np.int32),
            "expert_poses": path["poses"][k].astype(np.float32).reshape(-1, L + 1, 3),
            "final_pose": path["poses"][k, -1].astype(np.float32).reshape(-1, 3),
            "final_visible": fvis[k].astype(np.float32).reshape(-1, 2),
            "spawn_pose": path["spawn_pose"][k].astype(np.float32).reshape(-1, 3, 3),
            "spawn_valid": path["spawn_valid"][k].astype(bool).reshape(-1, 3),
            "spawn_d0": path["spawn_d0"][k].astype(np.float32).reshape(-1, 3),
            "d_start": path["d_start"][k].astype(np.float32)}


# ---------------------------------------------------------------------------
# The generate command: parallel, resumable
# ---------------------------------------------------------------------------

_WORKER = {}


def _init_worker(cfg_json, seed, partial, cache_dir):
    import jax

    if cache_dir:
        jax.config.update("jax_compilation_cache_dir", cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    _WORKER.update(cfg=DataConfig.from_json(cfg_json), seed=seed, partial=partial)


def _work(index):
    cfg, seed, partial = _WORKER["cfg"], _WORKER["seed"], _WORKER["partial"]
    marker = _started_path(partial, index)
    with open(marker, "w") as f:  # which worker holds the house: named if that worker dies
        f.write(str(os.getpid()))
    _write_partial(partial, index, process_house(cfg, seed, index))
    os.remove(marker)
    return index


class WorkerLostError(RuntimeError):
    """A generation worker died (killed, out of memory) before finishing its house; the houses
    finished are kept and the same command resumes from them."""


def _pooled(cfg, seed, partial, todo, workers):
    """Yield each house of `todo` as a pool of `workers` processes finishes it. A worker that dies
    breaks the pool (concurrent.futures notices a lost process, multiprocessing.Pool would wait
    for its task forever): the other workers are stopped and WorkerLostError names the house(s)
    the dead one held."""
    import concurrent.futures as cf
    import multiprocessing as mp

    import jax

    cache = jax.config.jax_compilation_cache_dir
    for old in glob.glob(os.path.join(partial, "house_*.started")):  # from a run that was itself killed
        os.remove(old)
    pool = cf.ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                  initargs=(cfg.to_json(), int(seed), partial, cache))
    finished = False
    try:
        for fut in cf.as_completed([pool.submit(_work, i) for i in todo]):
            try:
                yield fut.result()
            except cf.process.BrokenProcessPool:
                held = (int(os.path.basename(p)[6:11]) for p in glob.glob(os.path.join(partial, "house_*.started")))
                lost = sorted(i for i in held if _read_partial(partial, i) is None)
                done = sum(_read_partial(partial, i) is not None for i in range(cfg.n_houses))
                what = f"house {lost[0]}" if len(lost) == 1 else f"houses {lost}" if lost else "a house"
                raise WorkerLostError(
                    f"a generation worker died (killed or out of memory) while it made {what}; {done} of "
                    f"{cfg.n_houses} houses are finished and kept in {partial}: run the same command again to "
                    f"resume (fewer --workers if memory ran out)") from None
        finished = True
    finally:
        if not finished:  # stopped early (a lost worker, Ctrl-C, stop_after): the houses in hand are dropped
            for proc in list((pool._processes or {}).values()):
                proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)


def _started_path(partial, index):
    return os.path.join(partial, f"house_{index:05d}.started")


def _partial_path(partial, index):
    return os.path.join(partial, f"house_{index:05d}.pkl")


def _write_partial(partial, index, result):
    tmp = _partial_path(partial, index) + f".tmp{os.getpid()}"
    with open(tmp, "wb") as f:
        pickle.dump(result, f, protocol=4)
    os.replace(tmp, _partial_path(partial, index))


def _read_partial(partial, index):
    try:
        with open(_partial_path(partial, index), "rb") as f:
            return pickle.load(f)
    except Exception:  # a torn or foreign file: the house is simply redone
        return None


def generate(out: str, cfg: DataConfig, seed: int = 0, workers: int = 1, overwrite: bool = False,
             progress: bool = True, stop_after: int | None = None) -> dict:
    """Generate (or resume) the dataset in `out`; returns the manifest.

    `stop_after` (for tests of resumption): return after that many houses were newly done, as a kill would.
    """
    from mindjax.data import storage, writer

    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer (got {seed!r})")
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer (got {workers!r})")
    partial = os.path.join(out, PARTIAL)
    job = {"format_version": FORMAT_VERSION, "config": cfg.to_json(), "seed": int(seed)}
    if os.path.exists(os.path.join(out, storage.MANIFEST)) or (
            os.path.isdir(out) and os.listdir(out) and not os.path.isdir(partial)):
        if not overwrite:
            raise FileExistsError(f"{out!r} already holds a dataset or other files; pass --overwrite to replace it")
        shutil.rmtree(out)
    if os.path.isdir(partial):
        try:
            with open(os.path.join(partial, "job.json")) as f:
                old = json.load(f)
        except Exception:
            old = None
        if old != job:
            if not overwrite:
                raise FileExistsError(
                    f"{out!r} holds an unfinished generation with a different config or seed "
                    f"({os.path.join(partial, 'job.json')}); pass --overwrite to start over")
            shutil.rmtree(out)
    os.makedirs(partial, exist_ok=True)
    with open(os.path.join(partial, "job.json"), "w") as f:
        json.dump(job, f, sort_keys=True)

    todo = [i for i in range(cfg.n_houses) if _read_partial(partial, i) is None]
    from tqdm import tqdm

    bar = tqdm(total=cfg.n_houses, initial=cfg.n_houses - len(todo), desc="houses", unit="house",
               disable=not progress)
    done_now = 0
    if todo and workers == 1:
        for i in todo:
            _write_partial(partial, i, process_house(cfg, seed, i))
            bar.update()
            done_now += 1
            if stop_after is not None and done_now >= stop_after:
                bar.close()
                return {}
    elif todo:
        houses = _pooled(cfg, seed, partial, todo, workers)
        try:
            for _ in houses:
                bar.update()
                done_now += 1
                if stop_after is not None and done_now >= stop_after:
                    return {}
        finally:  # also on a lost worker or Ctrl-C: the pool's processes end before this returns
            houses.close()
            bar.close()
    bar.close()
    results = [_read_partial(partial, i) for i in range(cfg.n_houses)]
    if any(r is None for r in results):
        missing = [i for i, r in enumerate(results) if r is None]
        raise RuntimeError(f"houses {missing[:10]} could not be read back from {partial}")
    manifest = writer.write_dataset(out, cfg, int(seed), results, split_of_houses(cfg, seed))
    shutil.rmtree(partial)
    return manifest
