"""The map navigator's map as it is built: what it believes of each cell beside the truth, its
frontiers, the object it detected and the viewpoints it would accept, its path; next to the frame
it saw at that step.

    img = map_raster(layers)                               # (G, G) cells -> (G, G, 3) uint8, x right, y up
    map_episode_gif(path, frames, rasters, actions=...)    # the frame and the map, step by step
    map_panels(path, rasters, steps, titles)               # a few steps of the map, with a legend

Composed in NumPy so that each cell is one block of pixels (nearest neighbour, integer scale);
labels are rendered into bands that never cover a cell (`mindjax.viz.mental`'s text helper).
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from mindjax.viz.frames import _upscale, _write, save_gif, to_uint8
from mindjax.viz.mental import ACTION_COLORS, _paste_text

# what a cell shows, drawn in this order (later layers over earlier ones)
COLORS = {
    "unknown": (150, 150, 150),  # nothing seen there yet
    "free": (255, 255, 255),  # believed free
    "occupied": (20, 20, 20),  # believed occupied
    "truth_edge": (120, 190, 240),  # the true navigation grid's edge (the ground truth, for the reader only)
    "frontier": (250, 160, 30),  # frontier cells the navigator may walk to
    "viewpoints": (60, 190, 80),  # the cells the viewpoint rule accepts on the map
    "target": (220, 30, 200),  # cells holding the question's object by the map
    "path": (40, 80, 230),  # the agent's path so far
    "agent": (0, 20, 120),  # the agent's cell
    "goal": (255, 230, 0),  # the dataset's viewpoint (the success metric's centre)
}
LEGEND = {"unknown": "unknown", "free": "free (believed)", "occupied": "occupied (believed)",
          "truth_edge": "true navigable space's edge", "frontier": "frontier",
          "viewpoints": "accepted viewpoints", "target": "detected object", "path": "path", "agent": "agent",
          "goal": "dataset's viewpoint"}


def _edge(mask: np.ndarray) -> np.ndarray:
    """Cells of `mask` with a 4-neighbour outside it (or on the grid's border)."""
    p = np.pad(mask, 1, constant_values=False)
    inner = p[:-2, 1:-1] & p[2:, 1:-1] & p[1:-1, :-2] & p[1:-1, 2:]
    return mask & ~inner


def crop_box(mask: np.ndarray, margin: int = 4) -> tuple[slice, slice]:
    """(rows, cols) slices of a `map_raster` image around the cells of `mask` [i, j] (the house's
    navigation grid, say), `margin` cells beyond them."""
    ii, jj = np.nonzero(mask)
    if not len(ii):
        return slice(None), slice(None)
    n, k = mask.shape
    i0, i1 = max(ii.min() - margin, 0), min(ii.max() + margin + 1, n)
    j0, j1 = max(jj.min() - margin, 0), min(jj.max() + margin + 1, k)
    return slice(k - j1, k - j0), slice(i0, i1)  # rows are y from the top


def map_raster(layers: dict) -> np.ndarray:
    """(G_y, G_x, 3) uint8 image of one map, y up: `layers` maps names of COLORS to (G, G) bool
    masks indexed [i, j] = x index i, y index j (the map's own indexing). "truth" (the true
    navigation grid: where the agent's centre may stand), when given, is drawn as its edge over the
    belief; "path" may be a list of (i, j) cells instead of a mask; missing layers are not drawn."""
    some = next(v for v in layers.values() if isinstance(v, np.ndarray) and v.ndim == 2)
    img = np.empty(some.shape + (3,), np.uint8)
    img[:] = COLORS["unknown"]
    layers = dict(layers)
    truth = layers.pop("truth", None)
    if truth is not None:
        layers["truth_edge"] = _edge(np.asarray(truth, bool))
    path = layers.get("path")
    if path is not None and not (isinstance(path, np.ndarray) and path.ndim == 2 and path.dtype == bool):
        mask = np.zeros(some.shape, bool)
        ij = np.asarray(path, int).reshape(-1, 2)
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < some.shape[0]) & (ij[:, 1] >= 0) & (ij[:, 1] < some.shape[1])
        mask[ij[ok, 0], ij[ok, 1]] = True
        layers["path"] = mask
    for name in COLORS:
        if name in layers and name != "unknown":
            img[np.asarray(layers[name], bool)] = COLORS[name]
    return img.transpose(1, 0, 2)[::-1]  # [i, j] -> rows y (up), columns x


def _band(width: int, text: str, h: int = 14) -> np.ndarray:
    band = np.full((h, width, 3), 255, np.uint8)
    _paste_text(band, text, 0, 0, h, width)
    return band


def map_frames(frames, rasters, actions=None, labels: Optional[Sequence[str]] = None, height: int = 256) -> np.ndarray:
    """(T, 14 + height, W, 3) uint8: per step the frame (T, S, S, 3, floats in [0, 1]) and the map
    raster (T, Gy, Gx, 3 uint8) side by side, both scaled up by integers to about `height`, a label
    band on top (`labels[t]`, default the step and its action), the action's colour in the frame's
    corner."""
    frames, rasters = to_uint8(frames), np.asarray(rasters, np.uint8)
    if len(frames) != len(rasters):
        raise ValueError(f"{len(frames)} frames but {len(rasters)} map rasters")
    fs = max(1, height // frames.shape[1])
    ms = max(1, height // max(rasters.shape[1:3]))
    f, m = _upscale(frames, fs), _upscale(rasters, ms)
    H = max(f.shape[1], m.shape[1])
    W = f.shape[2] + 4 + m.shape[2]
    names = ("forward", "turn left", "turn right", "stop")
    out = []
    for t in range(len(f)):
        img = np.full((H, W, 3), 255, np.uint8)
        img[:f.shape[1], :f.shape[2]] = f[t]
        img[:m.shape[1], f.shape[2] + 4:] = m[t]
        if actions is not None and t < len(actions) and 0 <= int(actions[t]) < len(ACTION_COLORS):
            s = max(3, f.shape[1] // 10)
            img[f.shape[1] - s - 1:f.shape[1] - 1, 1:s + 1] = ACTION_COLORS[int(actions[t])]
        text = labels[t] if labels is not None else (
            f"step {t}" + (f": {names[int(actions[t])]}" if actions is not None and t < len(actions)
                           and 0 <= int(actions[t]) < 4 else ""))
        out.append(np.concatenate([_band(W, text), img], 0))
    return np.stack(out)


def map_episode_gif(path: str, frames, rasters, actions=None, labels=None, fps: float = 4.0) -> str:
    """Write `map_frames` as a looping GIF. Returns `path`."""
    return save_gif(path, map_frames(frames, rasters, actions, labels).astype(np.float32) / 255.0, fps=fps, scale=1)


def map_panels(path: str, rasters, titles: Sequence[str], scale: int = 2) -> str:
    """Write a PNG: the rasters (N, Gy, Gx, 3) side by side, each titled, and a colour legend
    below. Returns `path`."""
    rasters = _upscale(np.asarray(rasters, np.uint8), scale)
    n, h, w, _ = rasters.shape
    W = n * (w + 4) - 4
    top = np.full((14, W, 3), 255, np.uint8)
    row = np.full((h, W, 3), 255, np.uint8)
    for k in range(n):
        x = k * (w + 4)
        row[:, x:x + w] = rasters[k]
        _paste_text(top, titles[k], 0, x, 14, w)
    legend, band, x = [], np.full((14, W, 3), 255, np.uint8), 0
    for name, text in LEGEND.items():
        tw = 6 * len(text) + 6  # about the label's width at the text helper's 8 pt
        if x and x + 12 + tw > W:
            legend.append(band)
            band, x = np.full((14, W, 3), 255, np.uint8), 0
        band[3:11, x + 2:x + 10] = COLORS[name]
        _paste_text(band, text, 0, x + 12, 14, min(tw, W - x - 12), ha="left")
        x += 12 + tw + 8
    legend.append(band)
    _write(path, np.concatenate([top, row, *legend], 0))
    return path
