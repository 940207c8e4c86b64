"""Dataset statistics: counts, answer entropy, blindfold accuracy, expert paths, drops."""

from __future__ import annotations

import numpy as np

from mindjax.data.config import SPLITS
from mindjax.data.questions import QUESTION_TYPES
from mindjax.data.storage import Dataset, load_dataset, recovery_rows


def path_shape(actions, n_actions) -> dict:
    """Turns per forward and the mean length of the forward runs (maximal runs of consecutive forwards)
    of expert paths: actions (Q, L) padded with -1, n_actions (Q,) with the stop."""
    a = np.asarray(actions)
    live = np.arange(a.shape[1])[None] < np.asarray(n_actions)[:, None]
    fwd = (a == 0) & live
    turns = ((a == 1) | (a == 2)) & live
    starts = fwd & ~np.concatenate([np.zeros((len(a), 1), bool), fwd[:, :-1]], axis=1)
    n_f, n_t, n_runs = int(fwd.sum()), int(turns.sum()), int(starts.sum())
    return {"forwards": n_f, "turns": n_t, "turns_per_forward": round(n_t / n_f, 3) if n_f else None,
            "mean_forward_run": round(n_f / n_runs, 3) if n_runs else None}


def spawn_distances(d0, valid) -> dict:
    """Per spawn level: quantiles 10/50/90 of d_0 (m, geodesic, spawn to target) and the share within 0.3 m."""
    out = {}
    for k, T in enumerate((10, 30, 50)):
        x = np.asarray(d0)[:, k][np.asarray(valid)[:, k]]
        out[f"T-{T}"] = ({"n": int(len(x)), **{f"q{q}": round(float(np.percentile(x, q)), 3) for q in (10, 50, 90)},
                          "within_0.3m": round(float((x <= 0.3).mean()), 3)} if len(x) else {"n": 0})
    return out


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
    sel = lambda f: np.concatenate([ds[s].questions[f][ds[s].selected] for s in SPLITS])  # noqa: E731
    sel_len = sel("n_actions")
    recovery = {}
    for s in SPLITS:
        q = ds[s].questions
        r = recovery_rows(q["recovers"], ds[s].selected)
        if len(r):
            start = np.linalg.norm(q["start_pose"][r, :2] - q["target_pose"][r, :2], axis=1)
            recovery[s] = {"demos": len(r), "mean_length": round(float(q["n_actions"][r].mean()), 3),
                           "start_distance_q10_q50_q90": [round(float(np.percentile(start, p)), 3) for p in (10, 50, 90)]}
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
        "expert_path_shape": path_shape(sel("actions"), sel_len),
        "spawn_d0": spawn_distances(sel("spawn_d0"), sel("spawn_valid")),
        # behaviour cloning's extra paths: the selected questions' recovery demonstrations, per split
        "recovery_demos": recovery,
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
    ps = st["expert_path_shape"]
    lines += [f"  mean {st['expert_path_length']['mean_selected']} actions; turns per forward {ps['turns_per_forward']}, "
              f"mean forward run {ps['mean_forward_run']} forwards", "",
              "spawn distance d_0 to the target (m, geodesic): q10 / q50 / q90, share within 0.3 m"]
    for lvl, r in st["spawn_d0"].items():
        lines.append(f"  {lvl}: " + (f"{r['q10']} / {r['q50']} / {r['q90']}, {r['within_0.3m']} (n {r['n']})"
                                     if r["n"] else "no spawns"))
    lines += ["", "recovery demonstrations (expert paths back to the target from poses near it; bc's):"]
    for s, r in st["recovery_demos"].items():
        lo, mid, hi = r["start_distance_q10_q50_q90"]
        lines.append(f"  {s}: {r['demos']}, mean {r['mean_length']} actions, starting {lo} / {mid} / {hi} m "
                     "(q10 / q50 / q90, straight line) from the viewpoint")
    if not st["recovery_demos"]:
        lines.append("  none")
    d = st["dropped"]
    lines += ["", f"dropped: no viewpoint {d['no_viewpoint']}, expert failed {d['expert_failed']}, "
                  f"balancing {d['balancing']}; path too short for " +
              ", ".join(f"{k}: {v}" for k, v in d["path_too_short"].items())]
    return "\n".join(lines)
