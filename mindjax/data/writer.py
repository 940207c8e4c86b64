"""The dataset writer: per-house results assembled into the files of the on-disk format
(`mindjax.data.storage`, which reads them back), the manifest last.

    manifest = write_dataset(out, cfg, seed, results, house_split)   # mindjax.data.generate calls it

The question pool is balanced over the whole set (`mindjax.data.balance`), each split's recovery
demonstrations are appended after its questions, and the report holds the blindfold accuracy,
answer entropy, expert statistics and what was dropped.
"""

from __future__ import annotations

import json
import os
from collections import Counter

import numpy as np

from mindjax.data.balance import answer_entropy, balance
from mindjax.data.blindfold import blindfold_report
from mindjax.data.config import FORMAT_VERSION, SPLITS, DataConfig
from mindjax.data.questions import QUESTION_TYPES
from mindjax.data.storage import MANIFEST, SCENE_FIELDS, file_sha256, recovery_rows
from mindjax.data.vocab import ANSWER_VOCAB, MAX_QUESTION_TOKENS, QUESTION_VOCAB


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
        "files": {f: {"sha256": file_sha256(os.path.join(out, f)), "bytes": os.path.getsize(os.path.join(out, f))}
                  for f in sorted(files)},
    }
    _json_dump(os.path.join(out, MANIFEST), manifest)
    return manifest


# what a recovery demonstration's row takes from the question it recovers; the rest is its own path
_RECOVERY_COPIES = ("house", "type", "tokens", "answer", "referent", "subject", "room", "target_pose", "target_visible")
_RECOVERY_OWN = ("start_pose", "actions", "n_actions", "expert_poses", "final_pose", "final_visible", "spawn_pose",
                 "spawn_valid", "spawn_d0", "d_start")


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
