"""Answer balancing: re-sample questions so that, within each question template
(the question's full text: type, object and room filled in), the answers are
uniform, so that the question alone does not give its answer away.

Per split and question type, each text keeps `m` questions of each of its
answers, `m` being the count of its rarest answer; texts with fewer than
`min_answers` distinct answers are dropped (a text that always has the same
answer is a give-away, whatever else is done).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np


def balance(texts, answers, types, seed: int, min_answers, only_types=None) -> np.ndarray:
    """Boolean keep-mask over questions. `min_answers`: int, or {type: int}.

    `only_types`: balance just these question types and keep every question of the others."""
    texts, answers, types = list(texts), list(answers), list(types)
    n = len(texts)
    keep = np.zeros(n, bool)
    groups: dict[tuple, dict] = defaultdict(lambda: defaultdict(list))
    for i, (t, a, ty) in enumerate(zip(texts, answers, types)):
        groups[(ty, t)][a].append(i)
    rng = np.random.default_rng(seed)
    for (ty, t) in sorted(groups):
        by_answer = groups[(ty, t)]
        if only_types is not None and ty not in only_types:
            for idx in by_answer.values():
                keep[idx] = True
            continue
        need = min_answers[ty] if isinstance(min_answers, dict) else min_answers
        if len(by_answer) < need:
            continue
        m = min(len(v) for v in by_answer.values())
        for a in sorted(by_answer):
            idx = np.asarray(by_answer[a])
            keep[np.sort(rng.permutation(idx)[:m])] = True
    return keep


def answer_entropy(answers) -> dict:
    """Entropy (bits) of an answer list, and its ratio to the uniform entropy over the answers seen."""
    vals, counts = np.unique(np.asarray(answers), return_counts=True)
    if len(vals) == 0:
        return {"entropy_bits": 0.0, "normalized": 0.0, "n_answers": 0}
    p = counts / counts.sum()
    h = float(-(p * np.log2(p)).sum())
    return {"entropy_bits": round(h, 4), "normalized": round(h / np.log2(len(vals)), 4) if len(vals) > 1 else 0.0,
            "n_answers": int(len(vals))}
