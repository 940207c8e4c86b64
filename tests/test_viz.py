"""Pictures: mental-image grids and inset GIFs keep frame pixels exact; plots write PNGs."""

import imageio.v3 as iio
import numpy as np
import pytest

from mindjax.viz import (episode_gif_with_inset, future_frames, mental_image_grid, plot_episode_paths, plot_fewshot,
                         plot_learning_curves, plot_topdown, to_uint8)
from mindjax.viz.mental import BAND_H, LABEL_W, SEP

T, H, W = 7, 16, 16


def _frames(seed):
    """(T, H, W, 3) frames with values in {0, .5, 1} (few colours, so GIF palettes are exact)."""
    return np.random.default_rng(seed).integers(0, 3, (T, H, W, 3)).astype(np.float32) / 2


def _up(f, s):
    return to_uint8(f).repeat(s, 0).repeat(s, 1)


@pytest.mark.parametrize("labels", [False, True])
def test_grid_keeps_frames_exact(tmp_path, labels):
    real, imag, s, cols = _frames(0), _frames(1), 2, 3
    p = mental_image_grid(str(tmp_path / "g.png"), real, imag, scale=s, max_columns=cols, labels=labels)
    img = iio.imread(p)[..., :3]
    h, w = H * s, W * s
    lw, bh = (LABEL_W, BAND_H) if labels else (0, 0)
    pairs, pair_h = 3, bh + 2 * h + 2 * SEP  # 7 steps over 3 columns
    assert img.shape == (pairs * pair_h - SEP, lw + cols * (w + SEP) - SEP, 3)
    for i in range(T):
        r, c = divmod(i, cols)
        x, y = lw + c * (w + SEP), r * pair_h + bh
        np.testing.assert_array_equal(img[y:y + h, x:x + w], _up(real[i], s))
        np.testing.assert_array_equal(img[y + h + SEP:y + 2 * h + SEP, x:x + w], _up(imag[i], s))
    if labels:
        assert (img[:bh, lw:] < 128).any() and (img[bh:bh + h, :lw] < 128).any()  # some text was drawn


def test_grid_with_the_real_future_keeps_its_three_rows_exact(tmp_path):
    real, imag, s, cols, k = _frames(0), _frames(1), 2, 4, 2
    future = future_frames(real, k, T - 1)  # the last frame's step never happened: T - 1 seen
    # future[t] is the frame seen k steps on, white past the frames seen
    np.testing.assert_array_equal(future[:T - 1 - k], real[k:T - 1])
    assert (future[T - 1 - k:] == 1.0).all()
    p = mental_image_grid(str(tmp_path / "f.png"), real, imag, scale=s, max_columns=cols, future=future)
    img = iio.imread(p)[..., :3]
    h, w = H * s, W * s
    group_h = BAND_H + 3 * (h + SEP)
    assert img.shape == (2 * group_h - SEP, LABEL_W + cols * (w + SEP) - SEP, 3)  # 7 steps over 4 columns
    for i in range(T):
        g, c = divmod(i, cols)
        x, y = LABEL_W + c * (w + SEP), g * group_h + BAND_H
        for j, frames in enumerate((real, imag, future)):
            np.testing.assert_array_equal(img[y + j * (h + SEP):y + j * (h + SEP) + h, x:x + w], _up(frames[i], s))
    with pytest.raises(ValueError, match="row_labels: 3 rows need 3 labels"):
        mental_image_grid(str(tmp_path / "bad.png"), real, imag, future=future, row_labels=("a", "b"))
    with pytest.raises(ValueError, match=r"\(T, H, W, 3\)"):
        mental_image_grid(str(tmp_path / "bad.png"), real, imag, future=future[:3])
    assert not (tmp_path / "bad.png").exists()


def test_grid_planned_selects_columns(tmp_path):
    real, imag = _frames(0), _frames(1)
    planned = np.array([1, 0, 0, 1, 0, 1, 0], bool)
    img = iio.imread(mental_image_grid(str(tmp_path / "p.png"), real, imag, planned, scale=1, labels=False))
    assert img.shape[:2] == (2 * H + SEP, 3 * W + 2 * SEP)
    for c, t in enumerate([0, 3, 5]):
        np.testing.assert_array_equal(img[:H, c * (W + SEP):c * (W + SEP) + W, :3], to_uint8(real[t]))
    none = np.zeros(T, bool)  # no planner step: all steps shown
    img = iio.imread(mental_image_grid(str(tmp_path / "n.png"), real, imag, none, scale=1, labels=False))
    assert img.shape[1] == T * W + (T - 1) * SEP
    titled = mental_image_grid(str(tmp_path / "t.png"), real, imag, planned, titles=[f"t{i}" for i in range(T)])
    assert iio.imread(titled).shape[1] == LABEL_W + 3 * (2 * W + SEP) - SEP


def test_gif_inset(tmp_path):
    real, imag, s, frac = _frames(2), 1.0 - _frames(2), 3, 0.4
    gif = iio.imread(episode_gif_with_inset(str(tmp_path / "e.gif"), real, imag, scale=s, inset_fraction=frac),
                     index=None)[..., :3]
    fw = W * s
    iw = int(round(frac * fw))
    ih = iw  # square frames
    assert gif.shape == (T, H * s, fw, 3)
    box = np.zeros((H * s, fw), bool)
    box[:ih + 2, fw - iw - 2:] = True
    for t in range(T):
        up = _up(real[t], s)
        np.testing.assert_array_equal(gif[t][~box], up[~box])
        assert (gif[t][box] != up[box]).any()
        assert (gif[t][0, fw - iw - 2:] == 255).all()  # white border
        inset = gif[t][1:ih + 1, fw - iw - 1:fw - 1]
        src = to_uint8(imag[t])[np.arange(ih) * H // ih][:, np.arange(iw) * W // iw]
        np.testing.assert_array_equal(inset, src)
    acts = episode_gif_with_inset(str(tmp_path / "a.gif"), real, imag, scale=s, actions=np.arange(T) % 4)
    assert iio.imread(acts, index=None).shape[0] == T


@pytest.fixture(scope="module")
def house():
    from mindjax.scenes.config import HouseConfig
    from mindjax.scenes.generator import generate_house
    return generate_house(0, HouseConfig())


def test_frame_strip_labels_each_frame_with_its_step_and_action(tmp_path):
    from mindjax.viz import save_frame_strip
    from mindjax.viz.mental import BAND_H

    rng = np.random.default_rng(0)
    frames = rng.uniform(size=(6, 8, 8, 3)).astype(np.float32)
    img = iio.imread(save_frame_strip(str(tmp_path / "s.png"), frames, columns=3, scale=1, actions=[0, 0, 3, 1, 2]))
    f = to_uint8(frames)
    for i in range(6):
        r, c = divmod(i, 3)
        y, x = r * (BAND_H + 8 + 2), c * (8 + 2)
        np.testing.assert_array_equal(img[y + BAND_H:y + BAND_H + 8, x:x + 8], f[i])  # the frame, exact
        assert img[y:y + BAND_H, x:x + 8].min() < 128  # its band holds text
    bands = [img[0:BAND_H, c * 10:c * 10 + 8] for c in range(3)]  # t 0 forward, t 1 forward, t 2 stop
    assert not np.array_equal(bands[0], bands[2]) and not np.array_equal(bands[1], bands[2])
    plain = iio.imread(save_frame_strip(str(tmp_path / "p.png"), frames, columns=3, scale=1, labels=False))
    assert plain.shape[0] == 2 * (8 + 2)


def test_episode_paths(tmp_path, house):
    pts = house.free_points()
    expert = np.concatenate([pts[:20], np.zeros((20, 1))], 1)
    agents = {"PACMAN": pts[5:25], "MIND": pts[:18] + 0.05}
    p = tmp_path / "fig7.png"
    fig = plot_episode_paths(house, str(p), expert=expert, agents=agents, target=pts[19], title="fig 7")
    # each path is drawn through its own points, and in its colour at those points of the picture
    import matplotlib.colors as mcolors

    ax = fig.axes[0]
    lines = {ln.get_label(): ln for ln in ax.lines}
    for name, pose in {"expert": expert, **agents}.items():
        np.testing.assert_allclose(lines[name].get_xydata(), np.asarray(pose)[:, :2])
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    agg = FigureCanvasAgg(fig)  # the figure as drawn, in the pixels ax.transData maps to
    agg.draw()
    canvas = np.asarray(agg.buffer_rgba())[..., :3].astype(int)
    for name in agents:  # solid lines (the expert's is dashed: its points may fall in a gap)
        colour = np.array(mcolors.to_rgb(lines[name].get_color())) * 255
        px = ax.transData.transform(np.asarray(agents[name])[:, :2])
        near = 0
        for x, y in px:
            r, c = int(round(canvas.shape[0] - y)), int(round(x))
            patch = canvas[max(r - 2, 0):r + 3, max(c - 2, 0):c + 3]
            near += np.abs(patch - colour).sum(-1).min() < 90
        assert near >= 0.8 * len(px), (name, near, len(px))
    assert iio.imread(p)[..., :3].std() > 10
    plot_topdown(house, str(tmp_path / "plain.png"), paths={"expert": expert})  # unchanged call still works
    assert (tmp_path / "plain.png").exists() and not list(tmp_path.glob("*.tmp.png"))


def test_topdown_leaves_doorways_open_and_the_legend_beside_the_plan(tmp_path, house):
    import matplotlib.pyplot as plt

    assert house.doors, "the fixture house has doors"
    fig = plot_topdown(house, str(tmp_path / "t.png"), paths={"expert": house.free_points()[:5]}, target=(1.0, 1.0))
    ax = fig.axes[0]
    filled = [p for p in ax.patches if p.get_fill() and p.get_alpha() == 1.0]  # the walls, as drawn
    for door in house.doors:
        x, y = door.center
        inside = [p for p in filled if p.get_x() <= x <= p.get_x() + p.get_width()
                  and p.get_y() <= y <= p.get_y() + p.get_height()]
        assert not inside, f"a wall covers the doorway at {door.center}"
    overhead = house.box_center[:, 2] - house.box_half[:, 2] >= 1.5
    assert sum(not p.get_fill() for p in ax.patches) == int(overhead.sum()) > 0  # each lintel outlined
    fig.canvas.draw()
    legend, plan = ax.get_legend().get_window_extent(), ax.get_window_extent()
    assert legend.x0 >= plan.x1  # beside the plan: no room label or path beneath it
    plt.close(fig)


def _records(stages=("bc", "a2c")):
    recs = []
    for k, st in enumerate(stages):
        for i in range(10):
            recs.append({"step": k * 10 + i, "stage": st, "loss": 1.0 / (i + 1), "acc": None if i == 3 else i / 10})
    return recs


def test_learning_curves(tmp_path):
    p = plot_learning_curves(str(tmp_path / "c.png"), _records(), ["loss", "acc", "missing"], smooth=3)
    img = iio.imread(p)
    assert img.ndim == 3 and img[..., :3].std() > 10  # curves and axes drawn, not a blank canvas
    p = plot_learning_curves(str(tmp_path / "s.png"), _records(), "loss", stage="a2c", title="a2c")
    assert iio.imread(p).ndim == 3
    runs = {"MIND": _records(), "PACMAN": _records(("a2c",))}
    p = plot_learning_curves(str(tmp_path / "r.png"), runs, ["acc", "loss"])
    assert iio.imread(p).ndim == 3 and not list(tmp_path.glob("*.tmp.png"))
    with pytest.raises(ValueError, match="nope"):
        plot_learning_curves(str(tmp_path / "x.png"), _records(), ["nope", "nada"])
    # one panel per stage, each on its own scale; a loss falling over decades on a log axis
    recs = _records() + [{"step": 30 + i, "stage": "vae", "loss": 1e4 / (i + 1) ** 3} for i in range(10)]
    import matplotlib.pyplot as plt
    from mindjax.viz import curves
    seen = {}
    real_save = curves._save
    curves._save = lambda fig, path: (seen.update(fig=fig), real_save(fig, path))[1]
    try:
        plot_learning_curves(str(tmp_path / "st.png"), recs, "loss", per_stage=True)
    finally:
        curves._save = real_save
    axes = [ax for ax in seen["fig"].axes if ax.get_visible()]
    assert [ax.get_title() for ax in axes] == ["bc loss", "a2c loss", "vae loss"]
    assert [ax.get_yscale() for ax in axes] == ["linear", "linear", "log"]
    plt.close(seen["fig"])
    with pytest.raises(ValueError):
        plot_learning_curves(str(tmp_path / "x.png"), _records(), "loss", stage="vae")
    assert not (tmp_path / "x.png").exists()


def test_fewshot(tmp_path):
    results = {m: {n: {"mean": float(0.4 + b * np.log2(n / 50)), "interval": [0.3, 0.5 + b]} for n in (50, 100, 200, 400)}
               for m, b in (("PACMAN", 0.02), ("MIND", 0.05))}
    results["MIND"][400] = {"mean": None, "interval": [None, None]}  # a size with no valid episode: left out
    p = plot_fewshot(str(tmp_path / "f.png"), results, "qa_acc_T10", ylabel="QA accuracy")
    img = iio.imread(p)
    assert img.ndim == 3 and img[..., :3].std() > 10  # lines and bands drawn, not a blank canvas


def test_future_frames_at_the_next_planner_step():
    """ahead=None: the frame at the first planner step after t among the n seen, white where none."""
    real = _frames(0)  # T = 7 frames
    planned = np.array([1, 0, 0, 1, 1, 0, 1], bool)
    future = future_frames(real, None, T - 1, planned=planned)  # the step at T - 1 was not seen
    for t, s in ((0, 3), (1, 3), (2, 3), (3, 4), (4, None), (5, None), (6, None)):
        if s is None:
            assert (future[t] == 1.0).all(), t
        else:
            np.testing.assert_array_equal(future[t], real[s])
    with pytest.raises(ValueError, match="needs `planned`"):
        future_frames(real, None, T)
