"""Egocentric frames as pictures: a PNG strip and an animated GIF."""

from __future__ import annotations

import os

import imageio.v3 as iio
import numpy as np


def to_uint8(rgb) -> np.ndarray:
    """float [0, 1] frames -> uint8."""
    return (np.clip(np.asarray(rgb, np.float32), 0.0, 1.0) * 255 + 0.5).astype(np.uint8)


def _upscale(frames: np.ndarray, scale: int) -> np.ndarray:
    return frames.repeat(scale, axis=-3).repeat(scale, axis=-2) if scale > 1 else frames


def save_frame_strip(path: str, frames, columns: int = 10, scale: int = 2, every: int = 1, actions=None,
                     labels: bool = True) -> str:
    """Write frames (T, H, W, 3) as a grid PNG, `columns` per row, keeping every `every`-th frame.
    With `labels`, a band above each frame names its step ("t 12") and, given `actions` ((T,) or
    (T-1,) action ids: the one taken at each frame), the action taken there."""
    from mindjax.actions import ACTION_NAMES
    from mindjax.viz.mental import BAND_H, _paste_text

    keep = np.arange(0, len(frames), every)
    f = _upscale(to_uint8(frames)[keep], scale)
    t, h, w, _ = f.shape
    band = BAND_H if labels else 0
    acts = None if actions is None else np.asarray(actions).reshape(-1)
    rows = -(-t // columns)
    grid = np.full((rows * (band + h + 2), columns * (w + 2), 3), 255, np.uint8)
    for i in range(t):
        r, c = divmod(i, columns)
        y, x = r * (band + h + 2), c * (w + 2)
        if labels:
            step = int(keep[i])
            name = ACTION_NAMES[int(acts[step])] if acts is not None and step < len(acts) and 0 <= acts[step] < len(
                ACTION_NAMES) else ""
            _paste_text(grid, f"t {step} {name.replace('_', ' ')}".strip(), y, x, band, w)
        grid[y + band:y + band + h, x:x + w] = f[i]
    _write(path, grid)
    return path


def save_gif(path: str, frames, fps: float = 8.0, scale: int = 3) -> str:
    """Write frames (T, H, W, 3) as an animated GIF that loops."""
    f = _upscale(to_uint8(frames), scale)
    tmp = path + ".tmp.gif"
    iio.imwrite(tmp, list(f), duration=1000.0 / fps, loop=0)
    os.replace(tmp, path)
    return path


def _write(path: str, image: np.ndarray):
    tmp = path + ".tmp.png"
    iio.imwrite(tmp, image)
    os.replace(tmp, path)
