"""The pictures of one episode (`mindjax viz episode`, the quickstart's report) of the fixture run's
MIND agent: beneath each planner step's real frame and mental image, the frame the agent really saw
k actions later (k: the imagery stage's `ahead`), pixel for pixel."""

import os

import imageio.v3 as iio
import numpy as np

import train_helpers as th
from mindjax.data import load_dataset
from mindjax.eval.pictures import episode_pictures, record_episode
from mindjax.viz import to_uint8
from mindjax.viz.mental import BAND_H, LABEL_W, SEP, shown_steps

MAX_ACTIONS = 10


def test_episode_pictures_show_the_real_future_beneath_the_imagined(tiny, mind_run, tmp_path):
    ds = load_dataset(tiny)
    q = int(np.flatnonzero(ds["test"].questions["spawn_valid"][:, 0])[0])
    ep = episode_pictures(mind_run, q, str(tmp_path / "pics"), data=tiny, max_actions=MAX_ACTIONS)
    k = th.fixture_config().imagery.ahead
    assert ep["ahead"] == k
    assert all(os.path.getsize(p) > 1000 for p in ep["files"].values())
    tr = record_episode(mind_run, ds, "test", q, 0, MAX_ACTIONS)["trajectory"]  # the same greedy episode
    n = max(int(tr.n_actions), 1)
    rgb = to_uint8(tr.rgb[:n])
    idx = shown_steps(n, tr.planned[:n])
    img = iio.imread(ep["files"]["mental_images"])[..., :3]
    s = 2  # the grid's default scale
    h, w = rgb.shape[1] * s, rgb.shape[2] * s
    group_h = BAND_H + 3 * (h + SEP)
    for i, t in enumerate(idx):
        g, c = divmod(i, 12)
        x, y = LABEL_W + c * (w + SEP), g * group_h + BAND_H
        np.testing.assert_array_equal(img[y:y + h, x:x + w], rgb[t].repeat(s, 0).repeat(s, 1))
        future = img[y + 2 * (h + SEP):y + 2 * (h + SEP) + h, x:x + w]
        if t + k < n:
            np.testing.assert_array_equal(future, rgb[t + k].repeat(s, 0).repeat(s, 1))
        else:
            assert (future == 255).all()
