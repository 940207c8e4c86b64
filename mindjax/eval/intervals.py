"""Confidence intervals for evaluation results: a row's mean, and the paired difference of two rows.

    runs = [episode_arrays(evaluate(...)) for seed in seeds]          # one per navigator seed
    row = bootstrap_mean(runs, "d_T", "T-10")                          # {"mean", "interval", ...}
    c = paired_difference(runs_a, runs_b, "d_T", "T-10", higher_is_better=False)
    c["difference"], c["interval"], c["verdict"]

Two sources of noise make a row's figure: which test questions were drawn (the houses and their
targets) and which navigator seed was trained. The interval resamples both, hierarchically: each
bootstrap draw takes the questions with replacement (a question carries its episodes at every
level), and for each row its seeds with replacement, and recomputes the mean over the drawn seeds'
valid episodes of the drawn questions. A difference of two rows is *paired*: both rows are
resampled with the same questions, so what the questions share (a hard house is hard for every
navigator) cancels, and only rows evaluated on the same questions and levels can be compared
(anything else is refused, naming both). The seeds of the two rows are drawn independently: seed k
of one navigator shares nothing with seed k of another but the pretraining.

A claim "A beats B" is `supported` only when the 95% percentile interval of the difference
excludes zero in the claim's direction, `contradicted` when it excludes zero the other way, and a
`tie` when it holds zero.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from mindjax.eval.metrics import LEVELS

VERDICTS = ("supported", "contradicted", "tie", "untested (no valid episodes)")
N_BOOT = 4000  # draws: the 2.5% and 97.5% quantiles move by under 2% of the interval's width between runs
CONFIDENCE = 0.95
# per-episode metrics an experiment keeps for its intervals (its results file holds them)
EPISODE_METRICS = ("d_0", "d_T", "d_delta", "d_min", "stop", "episode_length", "path_length", "success",
                   "oracle_success", "spl", "accuracy")


class PairingError(ValueError):
    """Two rows (or results files) that were not evaluated on the same episodes."""


def episode_arrays(result: Mapping, metrics: Sequence[str] = EPISODE_METRICS) -> dict:
    """{"question", "level" (index into LEVELS), "valid", metric...}: NumPy arrays, one entry per
    episode, of an `evaluate` result (its "episodes" list) or of arrays already in that form."""
    if "episodes" not in result:
        return {k: np.asarray(v) for k, v in result.items()}
    eps = result["episodes"]
    out = {"question": np.array([e["question"] for e in eps], np.int64),
           "level": np.array([LEVELS.index(e["level"]) for e in eps], np.int64),
           "valid": np.array([e["valid"] for e in eps], bool)}
    for m in metrics:
        out[m] = np.array([e[m] for e in eps], np.float64)
    return out


def same_episodes(a: Mapping, b: Mapping) -> bool:
    return (np.array_equal(np.asarray(a["question"]), np.asarray(b["question"]))
            and np.array_equal(np.asarray(a["level"]), np.asarray(b["level"])))


def check_paired(groups: Mapping[str, Sequence[Mapping]]) -> None:
    """PairingError unless every run of every group ({name: runs}) holds the same episodes
    (questions and levels, in the same order)."""
    items = [(name, i, r) for name, runs in groups.items() for i, r in enumerate(runs)]
    if not items:
        return
    name0, i0, ref = items[0]
    for name, i, r in items[1:]:
        if not same_episodes(ref, r):
            qa, qb = set(np.asarray(ref["question"]).tolist()), set(np.asarray(r["question"]).tolist())
            raise PairingError(
                f"{name} (run {i}) and {name0} (run {i0}) were evaluated on different episodes "
                f"({len(r['question'])} against {len(ref['question'])}; {len(qa ^ qb)} questions in one only): "
                f"a paired comparison needs the same questions at the same levels")


def _select(runs: Sequence[Mapping], metric: str, level: str):
    """(values (S, E), valid (S, E), question (E,)) of `level` ("all" or one of LEVELS)."""
    if level != "all" and level not in LEVELS:
        raise ValueError(f"level must be one of {[*LEVELS, 'all']} (got {level!r})")
    if metric not in runs[0]:
        have = sorted(k for k in runs[0] if k not in ("question", "level", "valid"))
        raise ValueError(f"metric {metric!r} is not among the per-episode values ({', '.join(have)})")
    keep = np.ones(len(runs[0]["question"]), bool) if level == "all" else np.asarray(runs[0]["level"]) == LEVELS.index(level)
    vals = np.stack([np.asarray(r[metric], np.float64)[keep] for r in runs])
    valid = np.stack([np.asarray(r["valid"], bool)[keep] for r in runs]) & np.isfinite(vals)
    return np.where(valid, vals, 0.0), valid, np.asarray(runs[0]["question"])[keep]


def _resampled_means(vals, valid, seed_w, ep_w):
    """Bootstrap means: seed_w (R, S) seed counts, ep_w (R, E) episode counts -> (R,)."""
    num = np.einsum("rs,se,re->r", seed_w, vals * valid, ep_w)
    den = np.einsum("rs,se,re->r", seed_w, valid.astype(np.float64), ep_w)
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / den


def _draws(rng, questions, n_seeds: Sequence[int], n_boot: int):
    """Question counts expanded to episodes (R, E), and per row seed counts (R, S_i)."""
    uq, unit = np.unique(questions, return_inverse=True)
    q_w = rng.multinomial(len(uq), np.full(len(uq), 1.0 / len(uq)), size=n_boot)
    seeds = [rng.multinomial(s, np.full(s, 1.0 / s), size=n_boot).astype(np.float64) for s in n_seeds]
    return q_w[:, unit].astype(np.float64), seeds


def _interval(samples) -> list:
    s = samples[np.isfinite(samples)]
    if not len(s):
        return [None, None]
    a = (1 - CONFIDENCE) / 2
    lo, hi = np.quantile(s, [a, 1 - a])
    return [float(lo), float(hi)]


def bootstrap_mean(runs: Sequence[Mapping], metric: str, level: str = "all", n_boot: int = N_BOOT,
                   seed: int = 0) -> dict:
    """{"mean", "interval": [low, high] (95%), "n_seeds", "n"}: one row's mean of `metric` over its
    runs' valid episodes at `level`, its interval resampling questions and seeds (module docstring)."""
    check_paired({"row": runs})
    vals, valid, q = _select(runs, metric, level)
    if not valid.any():
        return {"mean": None, "interval": [None, None], "n_seeds": len(runs), "n": 0}
    ep_w, (seed_w,) = _draws(np.random.default_rng(seed), q, [len(runs)], n_boot)
    return {"mean": float(vals[valid].mean()), "interval": _interval(_resampled_means(vals, valid, seed_w, ep_w)),
            "n_seeds": len(runs), "n": int(valid.sum())}


def verdict(interval, higher_is_better: bool) -> str:
    """The claim "A beats B" from the interval of A - B (see the module docstring)."""
    lo, hi = interval
    if lo is None or hi is None:
        return VERDICTS[3]
    better, worse = (lo > 0, hi < 0) if higher_is_better else (hi < 0, lo > 0)
    return "supported" if better else "contradicted" if worse else "tie"


def paired_difference(a_runs: Sequence[Mapping], b_runs: Sequence[Mapping], metric: str, level: str = "all",
                      higher_is_better: bool = True, n_boot: int = N_BOOT, seed: int = 0,
                      names: tuple[str, str] = ("A", "B")) -> dict:
    """{"difference": mean(A) - mean(B), "interval": its 95% interval, "verdict", "a", "b"} for the
    claim "A beats B" on `metric` at `level` (lower is better where `higher_is_better` is False).
    A and B are lists of runs (one per navigator seed) over the same episodes; the questions are
    resampled jointly, each row's seeds on their own. PairingError when the episodes differ."""
    check_paired({names[0]: a_runs, names[1]: b_runs})
    va, ma, q = _select(a_runs, metric, level)
    vb, mb, _ = _select(b_runs, metric, level)
    a = {"mean": float(va[ma].mean()) if ma.any() else None, "n_seeds": len(a_runs), "n": int(ma.sum())}
    b = {"mean": float(vb[mb].mean()) if mb.any() else None, "n_seeds": len(b_runs), "n": int(mb.sum())}
    out = {"metric": metric, "level": level, "higher_is_better": bool(higher_is_better), "a": a, "b": b}
    if a["mean"] is None or b["mean"] is None:
        return {**out, "difference": None, "interval": [None, None], "verdict": VERDICTS[3]}
    ep_w, (sa, sb) = _draws(np.random.default_rng(seed), q, [len(a_runs), len(b_runs)], n_boot)
    diff = _resampled_means(va, ma, sa, ep_w) - _resampled_means(vb, mb, sb, ep_w)
    interval = _interval(diff)
    return {**out, "difference": a["mean"] - b["mean"], "interval": interval,
            "verdict": verdict(interval, higher_is_better)}


def fmt_interval(mean, interval, digits: int = 3) -> str:
    """'0.123 [0.100, 0.150]', or '–' without a mean."""
    if mean is None:
        return "–"
    lo, hi = interval
    if lo is None:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"
