"""Pictures of the map navigator's map (mindjax.viz.mapview, mindjax viz episode --driver map*):
cells land where the map's indexing says (x right, y up), each layer in its colour, the crop keeps
the house, and the written GIF holds one frame per action with the map beside the frame."""

from __future__ import annotations

import json

import imageio.v3 as iio
import numpy as np

from mindjax.viz.mapview import COLORS, crop_box, map_frames, map_raster


def test_cells_land_x_right_y_up_in_their_layer_colour():
    n, k = 6, 4  # x cells, y cells
    free = np.zeros((n, k), bool)
    free[0, 0] = True  # bottom left
    occ = np.zeros((n, k), bool)
    occ[5, 3] = True  # top right
    img = map_raster({"free": free, "occupied": occ, "path": [(2, 1), (99, 99)]})
    assert img.shape == (k, n, 3)
    assert tuple(img[k - 1, 0]) == COLORS["free"]
    assert tuple(img[0, n - 1]) == COLORS["occupied"]
    assert tuple(img[k - 1 - 1, 2]) == COLORS["path"]  # the off-grid path cell is dropped, not wrapped
    assert (img == COLORS["unknown"]).all(-1).sum() == n * k - 3


def test_truth_is_drawn_as_its_edge_over_the_belief_and_the_crop_keeps_it():
    truth = np.zeros((20, 12), bool)
    truth[5:10, 3:8] = True
    img = map_raster({"free": truth, "truth": truth})
    edge = (img == COLORS["truth_edge"]).all(-1)
    assert edge.sum() == 5 * 5 - 3 * 3
    assert (img == COLORS["free"]).all(-1).sum() == 3 * 3
    rows, cols = crop_box(truth, margin=1)
    assert (img[rows, cols] == COLORS["truth_edge"]).all(-1).sum() == edge.sum()
    assert img[rows, cols].shape[:2] == (5 + 2, 5 + 2)


def test_frames_sit_beside_their_map_with_a_label_band():
    frames = np.random.default_rng(0).random((3, 8, 8, 3)).astype(np.float32)
    rasters = np.zeros((3, 16, 10, 3), np.uint8)
    out = map_frames(frames, rasters, actions=[0, 1, 3], height=32)
    assert out.shape[0] == 3
    f = (np.clip(frames, 0, 1) * 255 + 0.5).astype(np.uint8).repeat(4, 1).repeat(4, 2)
    body = out[:, 14:]
    assert np.array_equal(body[:, 4:28, 5:32], f[:, 4:28, 5:32])  # the frame itself, away from the action mark
    assert (body[:, :32, 32 + 4:32 + 4 + 20] == 0).all()  # the map, scaled by 2
    assert (out[:, :14] < 255).any(axis=(1, 2, 3)).all()  # every band holds its label


def test_viz_episode_draws_the_map_navigators_episode(mind_run, tmp_path, capsys):
    from mindjax.cli import EXIT_REFUSED, main

    out = tmp_path / "pics"
    assert main(["viz", "episode", "--run", mind_run, "--question", "3", "--driver", "map-truth",
                 "--max-actions", "30", "--out", str(out)]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    n = int(res["metrics"]["episode_length"])
    gif = iio.imread(res["files"]["gif"], index=None)
    assert gif.shape[0] == n >= 1
    # every frame shows the path and the agent on the map; the last one at least as many path cells
    path = [(g[..., :3] == COLORS["path"]).all(-1).sum() for g in gif]
    assert all(p > 0 for p in path[1:]) and path[-1] >= path[0]
    panels = iio.imread(res["files"]["panels"])
    assert (panels[..., :3] == COLORS["truth_edge"]).all(-1).sum() > 100
    assert main(["viz", "episode", "--run", mind_run, "--question", "3", "--driver", "map", "--compare", mind_run,
                 "--out", str(out)]) == EXIT_REFUSED
    assert "--compare" in capsys.readouterr().err
