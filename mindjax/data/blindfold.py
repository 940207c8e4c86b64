"""The blindfold baseline: a question-only bag-of-words softmax regression.

It never sees the house. If it answers well above chance, the questions give
their answers away (EQA v1's weakness). One classifier per question type,
trained on the train split, scored on every split.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize

from mindjax.data.vocab import QUESTION_VOCAB


def bag_of_words(tokens: np.ndarray, vocab_size: int = len(QUESTION_VOCAB)) -> np.ndarray:
    """(N, L) token ids -> (N, V) word counts (padding and specials included; they carry no signal)."""
    x = np.zeros((tokens.shape[0], vocab_size), np.float64)
    np.add.at(x, (np.repeat(np.arange(tokens.shape[0]), tokens.shape[1]), tokens.ravel()), 1.0)
    return x


def fit_softmax(x: np.ndarray, y: np.ndarray, n_classes: int, l2: float = 1e-2, maxiter: int = 300):
    """Multinomial logistic regression with an L2 penalty, fitted by L-BFGS. Returns (W, b)."""
    n, d = x.shape
    onehot = np.eye(n_classes)[y]

    def loss(theta):
        w = theta[: d * n_classes].reshape(d, n_classes)
        b = theta[d * n_classes:]
        z = x @ w + b
        z = z - z.max(1, keepdims=True)
        lse = np.log(np.exp(z).sum(1, keepdims=True))
        logp = z - lse
        p = np.exp(logp)
        f = -(onehot * logp).sum() / n + 0.5 * l2 * (w * w).sum()
        g = (p - onehot) / n
        return f, np.concatenate([(x.T @ g + l2 * w).ravel(), g.sum(0)])

    theta0 = np.zeros(d * n_classes + n_classes)
    res = scipy.optimize.minimize(loss, theta0, jac=True, method="L-BFGS-B", options={"maxiter": maxiter})
    return res.x[: d * n_classes].reshape(d, n_classes), res.x[d * n_classes:]


def blindfold_report(tokens, answers, types, splits, type_names) -> dict:
    """Per question type: accuracy on each split of a BoW classifier trained on 'train', and chance 1/k.

    tokens (N, L) int, answers (N,) int, types (N,) int, splits (N,) array of split names.
    k is the number of distinct answers the type has in the data given.
    """
    tokens, answers, types, splits = map(np.asarray, (tokens, answers, types, splits))
    out = {}
    for t, name in enumerate(type_names):
        sel = types == t
        classes = np.unique(answers[sel])
        k = len(classes)
        entry = {"k": int(k), "chance": round(1.0 / k, 4) if k else None}
        tr = sel & (splits == "train")
        if k == 0 or not tr.any():
            entry.update({s: None for s in ("train", "val", "test")})
            out[name] = entry
            continue
        y = np.searchsorted(classes, answers)
        w, b = fit_softmax(bag_of_words(tokens[tr]), y[tr], k)
        for s in ("train", "val", "test"):
            m = sel & (splits == s)
            if not m.any():
                entry[s] = None
                continue
            pred = np.argmax(bag_of_words(tokens[m]) @ w + b, 1)
            entry[s] = round(float((pred == y[m]).mean()), 4)
            entry[f"n_{s}"] = int(m.sum())
        out[name] = entry
    return out
