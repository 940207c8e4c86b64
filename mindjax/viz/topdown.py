"""Top-down maps: the house plan with rooms labelled, furniture, and paths through it."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mindjax.scenes.catalogue import ROOM_STYLES  # noqa: E402
from mindjax.scenes.config import AGENT_TOP  # noqa: E402
from mindjax.scenes.house import House  # noqa: E402


def plot_topdown(house: House, path: str | None = None, paths: dict[str, np.ndarray] | None = None,
                 target=None, title: str | None = None, show_grid: bool = False, label_objects: bool = True,
                 styles: dict[str, dict] | None = None):
    """Draw the house from above; `paths` maps a legend name to an (T, 2 or 3) array of poses.

    `styles` optionally maps a path name to matplotlib line keywords (e.g. {"color": "k", "ls": "--"});
    paths without a given colour take the next colour of the default cycle.
    Returns the matplotlib Figure; writes a PNG when `path` is given.
    """
    W, D = house.size
    fig, ax = plt.subplots(figsize=(max(4.0, W * 0.55), max(4.0, D * 0.55)), dpi=110)
    if show_grid:
        free, origin = house.nav_grid()
        c = house.config.cell_size
        ax.imshow(free.T, origin="lower", cmap="Greys_r", alpha=0.25,
                  extent=(origin[0], origin[0] + free.shape[0] * c, origin[1], origin[1] + free.shape[1] * c))
    for room in house.rooms:
        x0, y0, x1, y1 = room.rect
        ax.add_patch(mpatches.Rectangle((x0, y0), x1 - x0, y1 - y0, color=ROOM_STYLES[room.type].floor_rgb, alpha=0.45, lw=0))
        ax.text((x0 + x1) / 2, y1 - 0.25, room.type.replace("_", " "), ha="center", va="top", fontsize=8, weight="bold")
    order = np.argsort(house.box_center[:, 2] + house.box_half[:, 2])  # taller boxes drawn last
    overhead = house.box_center[:, 2] - house.box_half[:, 2] >= AGENT_TOP  # clear above the agent: a door's lintel
    for i in order:
        c, h = house.box_center[i], house.box_half[i]
        xy, w, d = (c[0] - h[0], c[1] - h[1]), 2 * h[0], 2 * h[1]
        if overhead[i]:  # the doorway beneath stays open on the map, its lintel outlined
            ax.add_patch(mpatches.Rectangle(xy, w, d, fill=False, ec=(0.25, 0.25, 0.25), lw=0.6, ls=":"))
            continue
        color = (0.25, 0.25, 0.25) if house.box_is_wall[i] else tuple(house.box_rgba[i, :3])
        ax.add_patch(mpatches.Rectangle(xy, w, d, color=color, lw=0.3,
                                        ec="k" if not house.box_is_wall[i] else None, alpha=1.0 if house.box_is_wall[i] else 0.85))
    if label_objects:
        for o in house.objects:
            x0, y0, _, x1, y1, _ = o.aabb
            ax.text((x0 + x1) / 2, (y0 + y1) / 2, o.kind.replace("_", " "), fontsize=5, ha="center", va="center")
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    k = 0
    for name, p in (paths or {}).items():
        p = np.asarray(p)
        style = {"ls": "-", "lw": 1.8, **(styles or {}).get(name, {})}
        if "color" not in style:
            style["color"], k = colors[k % len(colors)], k + 1
        col = style["color"]
        ax.plot(p[:, 0], p[:, 1], label=name, **style)
        ax.plot(p[0, 0], p[0, 1], "o", color=col, ms=6)
        if p.shape[1] >= 3:
            ax.arrow(p[-1, 0], p[-1, 1], 0.3 * np.cos(p[-1, 2]), 0.3 * np.sin(p[-1, 2]), color=col, width=0.03)
    if target is not None:
        ax.plot(target[0], target[1], "*", color="gold", mec="k", ms=14, label="target")
    t = house.config.wall_thickness
    ax.set_xlim(-t - 0.2, W + t + 0.2)
    ax.set_ylim(-t - 0.2, D + t + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"house {house.seed}: {len(house.rooms)} rooms, {len(house.objects)} objects", fontsize=9)
    if paths or target is not None:  # beside the plan, where it covers no room label or path
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, framealpha=0.8, borderaxespad=0.0)
    fig.tight_layout()
    if path is not None:
        tmp = path + ".tmp.png"
        fig.savefig(tmp, bbox_inches="tight")  # the legend stands beside the axes
        os.replace(tmp, path)
    plt.close(fig)
    return fig


EXPERT_STYLE = {"color": "k", "ls": "--", "lw": 1.5}


def plot_episode_paths(house: House, path: str | None, expert=None, agents: dict[str, np.ndarray] | None = None,
                       target=None, title: str | None = None):
    """The paper's Figure 7: the house plan with the expert path (black, dashed) and one path per agent.

    expert: (T, 2 or 3) poses (x, y[, yaw]) or None; agents: name -> (T_i, 2 or 3) poses, e.g.
    {"PACMAN": ..., "MIND": ...}; target: (x, y) of the goal. Returns the Figure; writes a PNG at `path`.
    """
    paths = {} if expert is None else {"expert": expert}
    paths.update(agents or {})
    return plot_topdown(house, path, paths=paths, target=target, title=title, styles={"expert": EXPERT_STYLE})
