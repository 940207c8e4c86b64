"""Mental images: the agent's decoded imagined subgoals next to what it really saw.

Frames are composed in numpy so that every frame's pixels appear exactly (upscaled by an integer
`scale`, nearest neighbour) in the written picture; text labels are rendered by matplotlib into
separate bands that never overlap a frame.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Optional

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mindjax.viz.frames import _upscale, _write, save_gif, to_uint8

LABEL_W = 56  # px: width of the row-label column on the left of the grid (when labels are drawn)
BAND_H = 12  # px: height of the step-index band above each row pair (when labels are drawn)
SEP = 1  # px: white separator between frames and between row pairs

# action -> indicator colour: forward, left, right, stop
ACTION_COLORS = np.array([[40, 170, 60], [40, 110, 220], [240, 150, 20], [210, 30, 30]], np.uint8)


@lru_cache(maxsize=256)
def _text(s: str, width: int, height: int, fontsize: float = 8.0, ha: str = "center") -> np.ndarray:
    """Black text on white, centred (or, with ha="left", from the left edge), as a (height, width)
    uint8 image (255 = white)."""
    fig = Figure(figsize=(width / 72.0, height / 72.0), dpi=72)
    canvas = FigureCanvasAgg(fig)
    fig.text(0.5 if ha == "center" else 0.0, 0.5, s, ha=ha, va="center", fontsize=fontsize)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return rgba[:height, :width, :3].min(axis=-1)


def _paste_text(img: np.ndarray, s: str, y: int, x: int, h: int, w: int, ha: str = "center"):
    if h > 0 and w > 0:
        img[y:y + h, x:x + w] = np.minimum(img[y:y + h, x:x + w], _text(s, w, h, ha=ha)[..., None])


def _check_pair(real, imagined) -> tuple[np.ndarray, np.ndarray]:
    real, imagined = to_uint8(real), to_uint8(imagined)
    if real.ndim != 4 or real.shape[-1] != 3 or real.shape != imagined.shape:
        raise ValueError(f"real and imagined must both be (T, H, W, 3); got {real.shape} and {imagined.shape}")
    return real, imagined


def shown_steps(t: int, planned=None) -> np.ndarray:
    """Indices of the steps a grid shows: the planner steps of `planned` (T,) bool, or all if none are."""
    if planned is None:
        return np.arange(t)
    planned = np.asarray(planned, bool).reshape(-1)
    if planned.shape[0] != t:
        raise ValueError(f"planned has {planned.shape[0]} steps, frames have {t}")
    idx = np.flatnonzero(planned)
    return idx if idx.size else np.arange(t)


def mental_image_grid(path: str, real, imagined, planned=None, titles=None, scale: int = 2,
                      max_columns: int = 12, labels: bool = True, row_labels=None, future=None) -> str:
    """Write a PNG grid: per shown step a column with the real frame above the imagined one, and,
    with `future`, the real frame the imagination targets beneath them.

    real, imagined: (T, H, W, 3) float in [0, 1] (imagined[t] is the mental image decoded at step t,
    the agent's imagined subgoal); future: optional (T, H, W, 3), future[t] the frame the agent
    really saw at the step imagined[t] predicts (white where the episode ended before it);
    planned: optional (T,) bool, show only planner steps (all if none is set); titles: optional
    length-T strings above the columns (default: the step index); row_labels: one per row (default
    "real", "imagined", "real future"). Steps wrap onto several row groups of at most `max_columns`
    columns. With frames upscaled to (h, w) = (H*scale, W*scale), R rows (2, or 3 with `future`),
    L = LABEL_W and B = BAND_H if `labels` else 0, the frame of row j of the c-th column of row group
    g sits at x = L + c*(w+SEP), y = g*(B + R*h + R*SEP) + B + j*(h+SEP). Returns `path`.
    """
    real, imagined = _check_pair(real, imagined)
    rows = [real, imagined]
    if future is not None:
        rows.append(_check_pair(real, future)[1])
    row_labels = tuple(row_labels or ("real", "imagined", "real future")[:len(rows)])
    if len(row_labels) != len(rows):
        raise ValueError(f"row_labels: {len(rows)} rows need {len(rows)} labels (got {len(row_labels)})")
    idx = shown_steps(real.shape[0], planned)
    rows = [_upscale(x[idx], scale) for x in rows]
    n, h, w, _ = rows[0].shape
    cols, groups = min(n, max_columns), -(-n // max_columns)
    lw, bh = (LABEL_W, BAND_H) if labels else (0, 0)
    group_h = bh + len(rows) * (h + SEP)
    grid = np.full((groups * group_h - SEP, lw + cols * (w + SEP) - SEP, 3), 255, np.uint8)
    for i in range(n):
        g, c = divmod(i, max_columns)
        x, y = lw + c * (w + SEP), g * group_h + bh
        for j, frames in enumerate(rows):
            grid[y + j * (h + SEP):y + j * (h + SEP) + h, x:x + w] = frames[i]
        if labels:
            _paste_text(grid, str(titles[idx[i]]) if titles is not None else str(idx[i]), y - bh, x, bh, w)
    if labels:
        for g in range(groups):
            for j, label in enumerate(row_labels):
                _paste_text(grid, label, g * group_h + bh + j * (h + SEP), 0, h, lw - 2)
    _write(path, grid)
    return path


def future_frames(frames, ahead: Optional[int], n: int, planned=None) -> np.ndarray:
    """(T, H, W, 3): out[t] = frames[t + ahead] where t + ahead < n (the frames seen), else white.
    With ahead None, the frame at the next planner step: out[t] = frames[s] for the first s > t
    with planned[s] (planned (T,) bool, a planner-stepped imagery model's target), s < n."""
    frames = np.asarray(frames)
    out = np.ones_like(frames) if frames.dtype.kind == "f" else np.full_like(frames, 255)
    if ahead is None:
        if planned is None:
            raise ValueError("future_frames: ahead=None needs `planned`, the planner steps")
        plans = np.flatnonzero(np.asarray(planned, bool)[:n])
        t = np.arange(min(n, len(frames)))
        i = np.searchsorted(plans, t, side="right")  # the first planner step after t, if any
        has = i < len(plans)
        out[t[has]] = frames[plans[i[has]]]
    elif ahead < n:
        out[:n - ahead] = frames[ahead:n]
    return out


def inset_frames(real, imagined, scale: int = 3, inset_fraction: float = 0.4, actions=None) -> np.ndarray:
    """(T, H*scale, W*scale, 3) uint8: each real frame with imagined[t] inset in the top-right corner.

    The inset is `inset_fraction` of the frame width, resized from the imagined frame by nearest
    neighbour, inside a 1-px white border; the whole inset box is (ih+2, iw+2) px at the top-right
    corner. actions: optional (T,) ints (0 forward, 1 left, 2 right, 3 stop) drawn as a coloured
    square in the bottom-left corner.
    """
    real, imagined = _check_pair(real, imagined)
    _, H, W, _ = real.shape
    out = _upscale(real, scale).copy()
    fw = W * scale
    iw = max(1, min(fw - 2, int(round(inset_fraction * fw))))
    ih = max(1, min(H * scale - 2, int(round(iw * H / W))))
    rows, cols = np.arange(ih) * H // ih, np.arange(iw) * W // iw
    out[:, :ih + 2, fw - iw - 2:] = 255
    out[:, 1:ih + 1, fw - iw - 1:fw - 1] = imagined[:, rows][:, :, cols]
    if actions is not None:
        a = np.clip(np.asarray(actions, int).reshape(-1), 0, len(ACTION_COLORS) - 1)
        s = max(3, H * scale // 8)
        out[:, -s - 1:-1, 1:s + 1] = ACTION_COLORS[a][:, None, None]
    return out


def episode_gif_with_inset(path: str, real, imagined, fps: float = 6.0, scale: int = 3,
                           inset_fraction: float = 0.4, actions=None) -> str:
    """Write an animated GIF of the episode, real frames (T, H, W, 3) with the imagined next subgoal
    (T, H, W, 3) inset top-right (see `inset_frames`). Returns `path`."""
    frames = inset_frames(real, imagined, scale, inset_fraction, actions)
    return save_gif(path, frames.astype(np.float32) / 255.0, fps=fps, scale=1)  # save_gif takes [0, 1] floats
