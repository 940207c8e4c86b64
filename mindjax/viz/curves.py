"""Curves: learning curves from metrics.jsonl records, and few-shot accuracy vs number of questions."""

from __future__ import annotations

import math
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, path: str) -> str:
    """Write a figure as PNG atomically (tmp file, then os.replace) and close it."""
    tmp = path + ".tmp.png"
    fig.savefig(tmp)
    os.replace(tmp, path)
    plt.close(fig)
    return path


def _number(v) -> float | None:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def moving_average(y, window: int) -> np.ndarray:
    """Trailing moving average of (N,) values over `window` points (fewer at the start); 0 or 1 = off."""
    y = np.asarray(y, np.float64)
    if window <= 1 or y.size == 0:
        return y
    c = np.concatenate([[0.0], np.cumsum(y)])
    i = np.arange(1, y.size + 1)
    lo = np.maximum(0, i - window)
    return (c[i] - c[lo]) / (i - lo)


def _series(records, metric: str, stage: str | None) -> dict[str | None, tuple[np.ndarray, np.ndarray]]:
    """stage -> (steps (N,), values (N,)) sorted by step, for records carrying a numeric `metric`."""
    out: dict[str | None, list] = {}
    for r in records:
        v, s = _number(r.get(metric)), _number(r.get("step"))
        if v is None or s is None or (stage is not None and r.get("stage") != stage):
            continue
        out.setdefault(r.get("stage"), []).append((s, v))
    return {k: tuple(np.asarray(a).T) for k, a in ((k, sorted(p)) for k, p in out.items())}


def plot_learning_curves(path: str, records, metrics, stage: str | None = None, title: str | None = None,
                         smooth: int = 0, per_stage: bool = False) -> str:
    """Plot metrics against training step, one subplot per metric (per metric and stage with
    `per_stage`: stages' losses are on scales of their own, a pixel-sum VAE loss beside a
    cross-entropy). A panel whose values are all positive and span more than a decade has a log axis.

    records: a list of dicts as read from a run's metrics.jsonl (each with "step", "stage" and
    metric values, which may be None), giving one line per stage; or a dict run name -> such a list,
    giving one line per run (per run and stage where a run has several). stage: keep only that
    stage. smooth: moving-average window in points (0 = off; the raw curve is drawn faintly behind).
    Metrics with no numeric value are skipped; ValueError if none of `metrics` has any. Returns `path`.
    """
    metrics = [metrics] if isinstance(metrics, str) else list(metrics)
    runs = records if isinstance(records, dict) else {None: records}
    panels = []
    for m in metrics:
        lines = []
        for run, recs in runs.items():
            series = _series(recs, m, stage)
            for st, (x, y) in series.items():
                parts = [p for p in (run, st if run is None or len(series) > 1 else None) if p is not None]
                lines.append(("/".join(map(str, parts)) or m, x, y))
        if lines and per_stage:
            panels.extend((f"{label} {m}" if label != m else m, [(label, x, y)]) for label, x, y in lines)
        elif lines:
            panels.append((m, lines))
    if not panels:
        raise ValueError(f"none of the metrics {metrics} has a numeric value in the records"
                         + (f" of stage {stage!r}" if stage is not None else ""))
    ncols = min(3, len(panels))
    nrows = -(-len(panels) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.2 * nrows), dpi=100, squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (m, lines) in zip(axes.flat, panels):
        for k, (label, x, y) in enumerate(lines):
            col = colors[k % len(colors)]
            if smooth > 1:
                ax.plot(x, y, color=col, alpha=0.25, lw=0.8)
            ax.plot(x, moving_average(y, smooth), color=col, lw=1.5, label=label)
        ax.set_title(m, fontsize=9)
        ax.set_xlabel("step")
        values = np.concatenate([y for _, _, y in lines])
        if values.size and values.min() > 0 and values.max() > 10 * values.min():
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        if len(lines) > 1:
            ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_fewshot(path: str, results: dict[str, dict[int, dict]], metric: str, ylabel: str | None = None) -> str:
    """Plot a metric against the number of training questions, one line per method.

    results: method -> {n_questions: {"mean", "interval": [low, high]}} (an experiment's cells,
    `mindjax.experiments.common.summarise`); draws the mean with its 95% interval as a band (cells
    without a mean are left out) on a log2 x axis ticked at the given counts (e.g. 50, 100, 200,
    400). Returns `path`.
    """
    fig, ax = plt.subplots(figsize=(5.0, 3.6), dpi=100)
    ticks: set[int] = set()
    for name, by_n in results.items():
        pts = []
        for n, cell in sorted(by_n.items(), key=lambda kv: int(kv[0])):
            mean, (lo, hi) = _number(cell.get("mean")), cell.get("interval", (None, None))
            if mean is not None:
                pts.append((int(n), mean, mean if lo is None else lo, mean if hi is None else hi))
        if not pts:
            continue
        n, mean, lo, hi = map(np.asarray, zip(*pts))
        ticks.update(n.tolist())
        (line,) = ax.plot(n, mean, "o-", lw=1.5, ms=4, label=name)
        ax.fill_between(n, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
    ax.set_xscale("log", base=2)
    ticks_sorted = sorted(ticks)
    ax.set_xticks(ticks_sorted)
    ax.set_xticklabels([str(t) for t in ticks_sorted])
    ax.minorticks_off()
    ax.set_xlabel("number of training questions")
    ax.set_ylabel(ylabel or metric)
    ax.set_title(metric, fontsize=9)
    ax.grid(alpha=0.3)
    if ax.lines:
        ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)
