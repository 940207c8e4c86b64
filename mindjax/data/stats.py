"""Dataset statistics: counts, answer entropy, blindfold accuracy, expert paths, drops."""

from __future__ import annotations

import numpy as np

from mindjax.data.config import SPLITS
from mindjax.data.questions import QUESTION_TYPES
from mindjax.data.storage import Dataset, load_dataset


def dataset_stats(ds: Dataset | str) -> dict:
    if isinstance(ds, str):
        ds = load_dataset(ds)
    seeds = {s: set(ds[s].house_seed.tolist()) for s in SPLITS}
    shared = set()
    for i, a in enumerate(SPLITS):
        for b in SPLITS[i + 1:]:
            shared |= seeds[a] & seeds[b]
    rep = ds.report
    which = "balanced" if ds.config.balance else "unbalanced"
    blind = rep["blindfold"][which]
    counts = {s: {"houses": ds[s].n_houses, "questions": len(ds[s]),
                  "per_type": {t: int(((ds[s].questions["type"] == i) & ds[s].selected).sum())
                               for i, t in enumerate(QUESTION_TYPES)},
                  "spawns": {f"T-{T}": int((ds[s].questions["spawn_valid"][:, k] & ds[s].selected).sum())
                             for k, T in enumerate((10, 30, 50))}}
              for s in SPLITS}
    sel_len = np.concatenate([ds[s].questions["n_actions"][ds[s].selected] for s in SPLITS])
    return {
        "path": ds.path,
        "format_version": ds.manifest["format_version"],
        "preset": ds.config.preset,
        "seed": ds.manifest["seed"],
        "balance": ds.config.balance,
        "counts": counts,
        "houses_shared_between_splits": len(shared),
        "expert_replay_success": rep["expert"]["replay_success"],
        "blindfold_accuracy": {t: blind[t]["test"] for t in QUESTION_TYPES},
        "chance_accuracy": {t: blind[t]["chance"] for t in QUESTION_TYPES},
        "blindfold": rep["blindfold"],
        "answer_entropy": rep["answer_entropy"],
        "expert_path_length": {"histogram": rep["expert"]["path_length_histogram"],
                               "mean_selected": round(float(sel_len.mean()), 3) if len(sel_len) else None},
        "dropped": rep["dropped"],
    }


def format_stats(st: dict) -> str:
    lines = [f"dataset {st['path']} (format v{st['format_version']}, preset {st['preset']}, seed {st['seed']}, "
             f"balance {'on' if st['balance'] else 'off'})", ""]
    lines.append(f"{'split':6} {'houses':>6} {'questions':>9}  " + " ".join(f"{t:>11}" for t in QUESTION_TYPES)
                 + "   T-10  T-30  T-50")
    for s, c in st["counts"].items():
        lines.append(f"{s:6} {c['houses']:>6} {c['questions']:>9}  " + " ".join(f"{c['per_type'][t]:>11}" for t in QUESTION_TYPES)
                     + "  " + " ".join(f"{c['spawns'][k]:>5}" for k in ("T-10", "T-30", "T-50")))
    lines += ["", f"houses shared between splits: {st['houses_shared_between_splits']}",
              f"expert replay success: {st['expert_replay_success']}", "",
              "blindfold (question-only bag-of-words) accuracy, trained on train:"]
    for which, rep in st["blindfold"].items():
        lines.append(f"  {which}:")
        for t in QUESTION_TYPES:
            r = rep[t]
            lines.append(f"    {t:12} train {r['train']}  val {r['val']}  test {r['test']}  (chance 1/{r['k']} = {r['chance']})")
    lines += ["", "answer entropy (bits; normalised to the answers seen):"]
    for which, rep in st["answer_entropy"].items():
        lines.append(f"  {which}: " + ", ".join(f"{t} {rep[t]['entropy_bits']} ({rep[t]['normalized']})" for t in QUESTION_TYPES))
    h = st["expert_path_length"]["histogram"]
    lines += ["", "expert path length (actions):"]
    peak = max(h["counts"]) if h["counts"] and max(h["counts"]) else 1
    for lo, c in zip(h["edges"][:-1], h["counts"]):
        if c:
            lines.append(f"  {lo:4d}-{lo + 9:<4d} {c:6d} " + "#" * int(round(40 * c / peak)))
    d = st["dropped"]
    lines += ["", f"dropped: no viewpoint {d['no_viewpoint']}, expert failed {d['expert_failed']}, "
                  f"balancing {d['balancing']}; path too short for " +
              ", ".join(f"{k}: {v}" for k, v in d["path_too_short"].items())]
    return "\n".join(lines)
