"""The on-disk dataset format (version 5).

    DIR/manifest.json          format_version, generator config, seed, counts, sha256 + size of every file
    DIR/vocab.json             question and answer vocabularies
    DIR/houses.json            per house: index, seed, split, fingerprint, rooms
    DIR/report.json            balancing, blindfold accuracy, path lengths, dropped counts
    DIR/<split>/scene_*.npy    the split's houses as stacked SceneArrays fields (H, ...)
    DIR/<split>/house_seed.npy
    DIR/<split>/q_*.npy        its rows (Q, ...): tokens, answers, targets, expert actions and poses, spawns
    DIR/<split>/questions.json the rows' question texts and answers, readable

The paths are the minimum-action expert's (mindjax.sim.expert); spawns lie T actions before a path
reaches the target's position (`mindjax.data.expert.spawn_index`); viewpoints lie inside the
question's room (since version 4). Version 5 adds the train split's *recovery demonstrations*:
rows after the questions', one per question (`DataConfig.recovery_demos`), each with its
question's text, answer and target and an expert path of its own from a random pose near the
viewpoint (`recovery_range`), `recovers` = its question's row (-1 on a question's own row). They
are never selected (`Split.selected`, `len(split)`: the questions); behaviour cloning adds them
(`mindjax.train.batches.BatchSampler(recovery=...)`). Older versions are refused with the reason and the command that
regenerates them (RETIRED_VERSIONS). Frames are not stored; re-render them from
poses with `mindjax.sim.camera.render`.
Every file is written with plain `np.save` / sorted JSON, so a generation
writes the same bytes every time. `load_dataset` checks the manifest and every
file's size and sha256 before anything is read.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections import Counter

import numpy as np

from mindjax.data.balance import answer_entropy, balance
from mindjax.data.blindfold import blindfold_report
from mindjax.data.config import FORMAT_VERSION, PRESETS, SPLITS, DataConfig
from mindjax.data.questions import QUESTION_TYPES
from mindjax.data.vocab import ANSWER_VOCAB, MAX_QUESTION_TOKENS, QUESTION_VOCAB

MANIFEST = "manifest.json"
KNOWN_VERSIONS = (5,)
# versions this mindjax once wrote but no longer reads, and why
RETIRED_VERSIONS = {1: "its expert paths come from the old greedy expert (zig-zag walks that turn to the "
                       "viewpoint's heading in place at the end); version 2 holds minimum-action paths",
                    2: "its T-10/30/50 spawns count the final turns on the spot from the stop, so half of its "
                       "T-10 spawns stand on the target already; version 3 counts them from the arrival at "
                       "the target's position",
                    3: "some of its target viewpoints lie outside the question's room (just past a doorway), "
                       "where even the expert's in-room metrics r_T and r_e are 0; version 4 draws them "
                       "inside the room",
                    4: "it holds no recovery demonstrations (expert paths from poses near the target, off the "
                       "expert's own way in), which behaviour cloning trains on since version 5"}
SCENE_FIELDS = ("box_center", "box_half", "box_rgba", "box_is_wall", "box_object", "box_mask", "room_rect",
                "room_type", "room_mask", "bounds", "wall_height", "free", "grid_origin", "cell_size", "n_boxes")
QUESTION_FIELDS = ("house", "type", "tokens", "answer", "referent", "subject", "room", "target_pose",
                   "target_visible", "start_pose", "actions", "n_actions", "expert_poses", "final_pose",
                   "final_visible", "spawn_pose", "spawn_valid", "spawn_d0", "d_start", "balanced", "recovers")


class DatasetError(ValueError):
    """A dataset on disk is missing, damaged or of an unknown format; the message names the file."""


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _json_dump(path, obj):
    with open(path, "w") as f:
        json.dump(obj, f, sort_keys=True, indent=1)
        f.write("\n")


def _empty_questions(L):
    shapes = {"house": ((0,), np.int32), "type": ((0,), np.int8), "tokens": ((0, MAX_QUESTION_TOKENS), np.int32),
              "answer": ((0,), np.int32), "referent": ((0,), np.int32), "subject": ((0,), np.int32),
              "room": ((0,), np.int32), "target_pose": ((0, 3), np.float32), "target_visible": ((0, 2), np.float32),
              "start_pose": ((0, 3), np.float32), "actions": ((0, L), np.int8), "n_actions": ((0,), np.int32),
              "expert_poses": ((0, L + 1, 3), np.float32), "final_pose": ((0, 3), np.float32),
              "final_visible": ((0, 2), np.float32), "spawn_pose": ((0, 3, 3), np.float32),
              "spawn_valid": ((0, 3), bool), "spawn_d0": ((0, 3), np.float32), "d_start": ((0,), np.float32),
              "balanced": ((0,), bool), "recovers": ((0,), np.int32)}
    return {k: np.zeros(s, d) for k, (s, d) in shapes.items()}


def write_dataset(out: str, cfg: DataConfig, seed: int, results: list, house_split) -> dict:
    """Assemble per-house results into the dataset files and write the manifest last."""
    L = cfg.max_actions
    # -- the question pool, in house order ----------------------------------------------------------
    pool_text, pool_ans, pool_type, pool_split, pool_house = [], [], [], [], []
    for r in results:
        q = r["questions"]
        if q is None:
            continue
        n = len(q["text"])
        pool_text += q["text"]
        pool_ans += q["answer_text"]
        pool_type += [QUESTION_TYPES[t] for t in q["type"]]
        pool_split += [house_split[r["index"]]] * n
        pool_house += [r["index"]] * n
    pool_split = np.asarray(pool_split, object)
    bal = balance(pool_text, pool_ans, pool_type, seed=int(seed) * 7 + 3, min_answers=cfg.min_answers,
                  only_types=cfg.balance_types)
    if cfg.max_questions and bal.sum() > cfg.max_questions:
        idx = np.flatnonzero(bal)
        drop = np.random.default_rng([int(seed), 3]).choice(idx, len(idx) - cfg.max_questions, replace=False)
        bal[drop] = False
    selected = bal if cfg.balance else np.ones(len(bal), bool)

    files = []
    counts = {"houses": {}, "questions": {}, "questions_pool": {}, "per_type": {}}
    houses_json = []
    offset = 0
    per_split_q = {s: [] for s in SPLITS}
    for r in results:
        q = r["questions"]
        n = 0 if q is None else len(q["text"])
        if n:
            per_split_q[house_split[r["index"]]].append((r, bal[offset:offset + n]))
        offset += n
    for split in SPLITS:
        os.makedirs(os.path.join(out, split), exist_ok=True)
        hs = [r for r in results if house_split[r["index"]] == split]
        local = {r["index"]: i for i, r in enumerate(hs)}
        for f in SCENE_FIELDS:
            arr = np.stack([np.asarray(r["scene"][f]) for r in hs])
            np.save(os.path.join(out, split, f"scene_{f}.npy"), arr)
            files.append(f"{split}/scene_{f}.npy")
        np.save(os.path.join(out, split, "house_seed.npy"), np.asarray([r["seed"] for r in hs], np.int64))
        files.append(f"{split}/house_seed.npy")
        qs = _empty_questions(L)
        texts, answers = [], []
        parts = per_split_q[split]
        if parts:
            for k in qs:
                if k == "house":
                    qs[k] = np.concatenate([np.full(len(r["questions"]["text"]), local[r["index"]], np.int32)
                                            for r, _ in parts])
                elif k == "balanced":
                    qs[k] = np.concatenate([b for _, b in parts])
                elif k == "recovers":
                    continue  # _with_recovery_rows
                else:
                    qs[k] = np.concatenate([r["questions"][k] for r, _ in parts]).astype(qs[k].dtype)
            for r, _ in parts:
                texts += r["questions"]["text"]
                answers += r["questions"]["answer_text"]
            qs, texts, answers = _with_recovery_rows(qs, texts, answers, parts)
        for k, v in qs.items():
            np.save(os.path.join(out, split, f"q_{k}.npy"), v)
            files.append(f"{split}/q_{k}.npy")
        _json_dump(os.path.join(out, split, "questions.json"), {"text": texts, "answer": answers})
        files.append(f"{split}/questions.json")
        sel = (qs["balanced"] if cfg.balance else np.ones(len(texts), bool)) & (qs["recovers"] < 0)
        counts["recovery_demos"] = counts.get("recovery_demos", {})
        counts["recovery_demos"][split] = len(recovery_rows(qs["recovers"], sel))
        counts["houses"][split] = len(hs)
        counts["questions"][split] = int(sel.sum())
        counts["questions_pool"][split] = int((qs["recovers"] < 0).sum())
        counts["per_type"][split] = {t: int(((qs["type"] == i) & sel).sum()) for i, t in enumerate(QUESTION_TYPES)}
        for r in hs:
            houses_json.append({"index": r["index"], "seed": r["seed"], "split": split, "fingerprint": r["fingerprint"],
                                "rooms": r["rooms"], "n_objects": r["n_objects"], "n_boxes": r["n_boxes"]})
    counts["questions"]["total"] = int(sum(counts["questions"][s] for s in SPLITS))
    houses_json.sort(key=lambda h: h["index"])
    _json_dump(os.path.join(out, "houses.json"), houses_json)
    _json_dump(os.path.join(out, "vocab.json"), {"question": list(QUESTION_VOCAB.tokens),
                                                 "answer": list(ANSWER_VOCAB.tokens),
                                                 "question_types": list(QUESTION_TYPES),
                                                 "max_question_tokens": MAX_QUESTION_TOKENS})
    files += ["houses.json", "vocab.json"]
    _json_dump(os.path.join(out, "report.json"), _report(out, cfg, results, pool_text, pool_ans, pool_type,
                                                         pool_split, bal, selected))
    files.append("report.json")
    manifest = {
        "format": "mindjax-eqa", "format_version": FORMAT_VERSION, "config": cfg.to_json(), "seed": int(seed),
        "counts": counts,
        "files": {f: {"sha256": _sha256(os.path.join(out, f)), "bytes": os.path.getsize(os.path.join(out, f))}
                  for f in sorted(files)},
    }
    _json_dump(os.path.join(out, MANIFEST), manifest)
    return manifest


# what a recovery demonstration's row takes from the question it recovers; the rest is its own path
_RECOVERY_COPIES = ("house", "type", "tokens", "answer", "referent", "subject", "room", "target_pose", "target_visible")
_RECOVERY_OWN = ("start_pose", "actions", "n_actions", "expert_poses", "final_pose", "final_visible", "spawn_pose",
                 "spawn_valid", "spawn_d0", "d_start")


def recovery_rows(recovers: np.ndarray, rows) -> np.ndarray:
    """The rows (indices) of the recovery demonstrations of question rows `rows` (indices or a
    boolean mask over the split), given the split's `recovers` field."""
    rows = np.asarray(rows)
    if rows.dtype == bool:
        rows = np.flatnonzero(rows)
    return np.flatnonzero(np.isin(recovers, rows))


def _with_recovery_rows(qs: dict, texts: list, answers: list, parts: list):
    """Append the split's recovery demonstrations (`mindjax.data.generate`) after its questions: one
    row each, `recovers` = the row of its question (-1 on a question's own row), never balanced
    (selected): its question's text, answer and target, its own path (and spawns along it)."""
    n = len(qs["type"])
    qs["recovers"] = np.full(n, -1, np.int32)
    base, own, rows = 0, {k: [] for k in _RECOVERY_OWN}, []
    for r, _ in parts:
        rec = r.get("recovery")
        if rec is not None and len(rec["recovers"]):
            rows.append(base + rec["recovers"])
            for k in _RECOVERY_OWN:
                own[k].append(rec[k])
        base += len(r["questions"]["text"])
    if not rows:
        return qs, texts, answers
    idx = np.concatenate(rows).astype(np.int32)
    m = len(idx)
    add = {k: qs[k][idx] for k in _RECOVERY_COPIES}
    add.update({k: np.concatenate(v).astype(qs[k].dtype) for k, v in own.items()})
    add.update(balanced=np.zeros(m, bool), recovers=idx)
    qs = {k: np.concatenate([v, add[k]]).astype(v.dtype) for k, v in qs.items()}
    return qs, texts + [texts[i] for i in idx], answers + [answers[i] for i in idx]


def _report(out, cfg, results, text, ans, types, splits, bal, selected) -> dict:
    from mindjax.data.vocab import encode

    tokens = np.stack([encode(t) for t in text]) if text else np.zeros((0, MAX_QUESTION_TOKENS), np.int32)
    ans_id = np.asarray([ANSWER_VOCAB.id(a) for a in ans], np.int64)
    type_id = np.asarray([QUESTION_TYPES.index(t) for t in types], np.int64)
    blind = {}
    for name, mask in (("balanced", bal), ("unbalanced", np.ones(len(bal), bool))):
        blind[name] = blindfold_report(tokens[mask], ans_id[mask], type_id[mask], splits[mask], QUESTION_TYPES)
    entropy = {}
    for name, mask in (("balanced", bal), ("unbalanced", np.ones(len(bal), bool))):
        entropy[name] = {t: answer_entropy([a for a, ty, m in zip(ans, types, mask) if ty == t and m])
                         for t in QUESTION_TYPES}
    counts = Counter()
    for r in results:
        counts.update(r["counts"])
    lengths = np.concatenate([r["questions"]["n_actions"] for r in results if r["questions"] is not None] or [[]])
    spawn = np.concatenate([r["questions"]["spawn_valid"] for r in results if r["questions"] is not None]
                           or [np.zeros((0, 3), bool)])
    # spawns of the selected questions
    sel_spawn = spawn[selected] if len(spawn) else spawn
    edges = list(range(0, cfg.max_actions + 10, 10))
    hist, _ = np.histogram(lengths, bins=edges)
    attempts = counts.get("expert_attempts", 0)
    failed = counts.get("expert_failed", 0)
    return {
        "blindfold": blind,
        "answer_entropy": entropy,
        "expert": {"attempts": int(attempts), "failed": int(failed),
                   "no_path": int(counts.get("expert_no_path", 0)),
                   "search_overflow": int(counts.get("expert_search_overflow", 0)),
                   "replay_success": round(1 - failed / attempts, 6) if attempts else None,
                   "path_length_histogram": {"edges": edges, "counts": hist.tolist()},
                   "path_length_mean": round(float(lengths.mean()), 3) if len(lengths) else None},
        "dropped": {"no_viewpoint": int(counts.get("no_viewpoint", 0)), "expert_failed": int(failed),
                    "balancing": int(len(bal) - bal.sum()),
                    "path_too_short": {f"T-{t}": int((~sel_spawn[:, i]).sum()) for i, t in enumerate((10, 30, 50))}},
        "candidates": int(counts.get("candidates", 0)),
    }


# ---------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------


def read_manifest(path: str) -> dict:
    mpath = os.path.join(path, MANIFEST)
    if not os.path.isdir(path):
        raise DatasetError(f"{path}: no such dataset folder")
    if not os.path.exists(mpath):
        raise DatasetError(f"{mpath}: missing (not a mindjax dataset, or its generation did not finish)")
    try:
        with open(mpath) as f:
            m = json.load(f)
    except (OSError, ValueError) as e:
        raise DatasetError(f"{mpath}: unreadable manifest ({e})") from None
    if not isinstance(m, dict) or "format_version" not in m or "files" not in m:
        raise DatasetError(f"{mpath}: not a dataset manifest (no format_version / files)")
    v = m["format_version"]
    if v in RETIRED_VERSIONS:
        cfg = m.get("config") if isinstance(m.get("config"), dict) else {}
        name = cfg.get("preset") if cfg.get("preset") in PRESETS else "NAME"
        raise DatasetError(f"{mpath}: dataset format version {v} is no longer read by this mindjax "
                           f"(it reads {list(KNOWN_VERSIONS)}): {RETIRED_VERSIONS[v]}. Regenerate it: "
                           f"mindjax data generate --preset {name} --out {path} --overwrite")
    if v not in KNOWN_VERSIONS:
        raise DatasetError(f"{mpath}: format version {v!r} is not known "
                           f"(this mindjax reads {list(KNOWN_VERSIONS)})")
    return m


def verify(path: str) -> dict:
    """Check the manifest and every listed file (presence, size, sha256); return the manifest."""
    m = read_manifest(path)
    for rel, meta in m["files"].items():
        p = os.path.join(path, rel)
        if not os.path.exists(p):
            raise DatasetError(f"{p}: missing (listed in {MANIFEST})")
        size = os.path.getsize(p)
        if size != meta["bytes"]:
            raise DatasetError(f"{p}: {'truncated' if size < meta['bytes'] else 'grown'} "
                               f"({size} bytes, manifest says {meta['bytes']})")
        if _sha256(p) != meta["sha256"]:
            raise DatasetError(f"{p}: altered (sha256 differs from {MANIFEST})")
    try:
        DataConfig.from_json(m["config"])
    except (TypeError, ValueError) as e:
        raise DatasetError(f"{os.path.join(path, MANIFEST)}: bad generator config ({e})") from None
    return m


@dataclasses.dataclass
class Split:
    name: str
    scenes: dict  # field -> (H, ...) array
    house_seed: np.ndarray
    questions: dict  # field -> (Q, ...) array, the whole pool
    text: list
    answer_text: list
    selected: np.ndarray  # (Q,) bool: the questions of the dataset (balanced subset when balancing is on)
    # the distance fields to its questions' targets, solved on first use (mindjax.data.targets)
    target_fields: object = dataclasses.field(default=None, repr=False, compare=False)

    @property
    def n_houses(self) -> int:
        return len(self.house_seed)

    def __len__(self) -> int:
        return int(self.selected.sum())


@dataclasses.dataclass
class Dataset:
    path: str
    manifest: dict
    config: DataConfig
    splits: dict
    report: dict
    vocab: dict

    def __getitem__(self, split) -> Split:
        if split not in self.splits:
            raise KeyError(f"no split {split!r}; splits: {list(self.splits)}")
        return self.splits[split]


def _load_npy(p):
    try:
        return np.load(p, allow_pickle=False)
    except Exception as e:
        raise DatasetError(f"{p}: unreadable array ({e})") from None


def _load_json(p):
    try:
        with open(p) as f:
            return json.load(f)
    except Exception as e:
        raise DatasetError(f"{p}: unreadable JSON ({e})") from None


def load_dataset(path: str, verify_files: bool = True) -> Dataset:
    m = verify(path) if verify_files else read_manifest(path)
    cfg = DataConfig.from_json(m["config"])
    vocab = _load_json(os.path.join(path, "vocab.json"))
    if vocab.get("question") != list(QUESTION_VOCAB.tokens) or vocab.get("answer") != list(ANSWER_VOCAB.tokens):
        raise DatasetError(f"{os.path.join(path, 'vocab.json')}: vocabulary differs from this mindjax's")
    splits = {}
    for s in SPLITS:
        d = os.path.join(path, s)
        scenes = {f: _load_npy(os.path.join(d, f"scene_{f}.npy")) for f in SCENE_FIELDS}
        qs = {f: _load_npy(os.path.join(d, f"q_{f}.npy")) for f in QUESTION_FIELDS}
        qj = _load_json(os.path.join(d, "questions.json"))
        sel = (qs["balanced"] if cfg.balance else np.ones(len(qs["type"]), bool)) & (qs["recovers"] < 0)
        splits[s] = Split(s, scenes, _load_npy(os.path.join(d, "house_seed.npy")), qs, qj["text"], qj["answer"], sel)
    return Dataset(path, m, cfg, splits, _load_json(os.path.join(path, "report.json")), vocab)
