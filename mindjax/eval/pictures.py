"""Pictures of one evaluated episode: what the agent saw beside what it imagined and the frame it
really saw at the step it imagined, a GIF with the imagined subgoal inset, and the top-down paths of
several agents with the expert's (Figure 7); for the map navigator, its map as it is built.

    episode_pictures(run, question, out_dir, data=None, split="test", level=0, others={"PACMAN": run2})
    map_episode_pictures(run, question, out_dir, driver="map")    # or "map-truth"
"""

from __future__ import annotations

import os
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.data.spawns import SPAWN_LEVELS
from mindjax.data.loader import Loader
from mindjax.data.storage import Dataset, load_dataset
from mindjax.eval.evaluate import EVAL_MAX_ACTIONS, evaluate_batch, load_agent, resolve_agent
from mindjax.eval.metrics import DEFAULT_SUCCESS_RADIUS
from mindjax.sim.camera import CameraConfig
from mindjax.sim.env import EnvConfig, EQAEnv


def _check_question(ds: Dataset, split: str, question: int, level: int):
    sp = ds[split]
    if not 0 <= question < len(sp.questions["type"]):
        raise ValueError(f"--question: {question} is not a question index of the {split!r} split "
                         f"(0..{len(sp.questions['type']) - 1})")
    if not bool(sp.questions["spawn_valid"][question, level]):
        raise ValueError(f"question {question} of {split!r} has no {SPAWN_LEVELS[level]} spawn (its path is too short)")


def _item0(tree):
    """Batch item 0 of a trajectory whose leaves are (T, B, ...) or (B,)."""
    return jax.tree.map(lambda x: np.asarray(x)[:, 0] if np.ndim(x) >= 2 else np.asarray(x)[0], tree)


def record_episode(run, ds: Dataset, split: str, question: int, level: int = 0,
                   max_actions: int = EVAL_MAX_ACTIONS, seed: int = 0, nav_stage: Optional[str] = None) -> dict:
    """One greedy episode of a run's agent (its navigator from `nav_stage`, default load_agent's;
    `run` may be a loaded (agent, params, info) instead, as `load_pretrained` gives) on `question`
    (an index into the split's questions) from spawn `level`: the Trajectory of batch item 0, the
    agent and its params, the metrics."""
    agent, params, info = resolve_agent(run, nav_stage)
    _check_question(ds, split, question, level)
    sp = ds[split]
    batch = Loader(ds, split, 1).batch(np.array([question], np.int32))
    s = agent.config.image_size
    env = EQAEnv(EnvConfig(camera=CameraConfig(width=s, height=s), max_actions=max_actions))
    out = jax.device_get(evaluate_batch(agent, env, params, jax.random.key(seed), batch,
                                        jnp.asarray(sp.questions["room"][[question]]),
                                        jnp.full((1,), level, jnp.int32), record=True))
    return {"agent": agent, "params": params, "info": info, "trajectory": _item0(out["trajectory"]),
            "metrics": {k: float(np.asarray(v)[0]) for k, v in out["metrics"].items()}}


def record_map_episode(run: str, ds: Dataset, split: str, question: int, level: int = 0, driver: str = "map",
                       max_actions: int = EVAL_MAX_ACTIONS, seed: int = 0) -> dict:
    """One episode of the map navigator (`driver` "map" | "map-truth") with a run's perception and
    answerer: its MapTrajectory (batch item 0, with frames and the map after every step) and the
    metrics, as `record_episode` gives for the agent."""
    from mindjax.eval.map_driver import evaluate_map_batch, map_inputs
    from mindjax.train.episodes import spawn_episodes

    agent, params, info = load_agent(run, need_navigator=False)
    _check_question(ds, split, question, level)
    sp = ds[split]
    batch = Loader(ds, split, 1, target_fields=True).batch(np.array([question], np.int32))
    s = agent.config.image_size
    env = EQAEnv(EnvConfig(camera=CameraConfig(width=s, height=s), max_actions=max_actions))
    eps = spawn_episodes(batch, jnp.full((1,), level, jnp.int32), jnp.asarray(sp.questions["room"][[question]]))
    tc, bc = map_inputs(ds, split, [question])
    out = jax.device_get(evaluate_map_batch(agent, env, params, jax.random.key(seed), eps, tc, bc, driver,
                                            DEFAULT_SUCCESS_RADIUS, record=True))
    return {"agent": agent, "params": params, "info": info, "trajectory": _item0(out["trajectory"]),
            "metrics": {k: float(np.asarray(v)[0]) for k, v in out["metrics"].items()}}


@jax.jit
def _map_layers(maps, poses):
    """Per step (T, G, G) bool layers of the map after it, at the pose then (`mindjax.viz.mapview`)."""
    from mindjax.sim import mapping

    def one(m, pose):
        free, occupied, _ = mapping.occupancy(m)
        views, _, _ = mapping.viewpoint_cells(m)
        _, cells, w = mapping.detect(m)
        i, j, inside = mapping.cell_index(m, cells)
        target = jnp.zeros(m.free.shape, bool).at[i, j].max((w > 0) & inside)
        return {"free": free, "occupied": occupied, "frontier": mapping.frontier(m, pose), "viewpoints": views,
                "target": target}

    return jax.vmap(one)(maps, poses)


def episode_pictures(run, question: int, out_dir: str, data: Optional[str] = None, split: str = "test",
                     level: int = 0, others: Optional[dict] = None, max_actions: int = EVAL_MAX_ACTIONS,
                     nav_stage: Optional[str] = None) -> dict:
    """Write mental_images_q<Q>.png (MIND runs), episode_q<Q>.gif and topdown_q<Q>.png into
    out_dir; `others` maps a legend name to another run whose path is drawn on the same map;
    `nav_stage`: the run's navigator from that stage (default: load_agent's). `run` may be a
    loaded (agent, params, info) instead (`mindjax.load_pretrained`'s; then pass `data`)."""
    from mindjax.scenes.generator import generate_house
    from mindjax.eval.imagery import trained_ahead
    from mindjax.viz import episode_gif_with_inset, future_frames, mental_image_grid, plot_episode_paths

    loaded = resolve_agent(run, nav_stage)
    info = loaded[2]
    ds = load_dataset(data or info["data"]) if (data or info["data"]) else None
    if ds is None:
        raise ValueError(f"{info.get('pretrained') or run!r} does not record its dataset; pass --data DIR")
    os.makedirs(out_dir, exist_ok=True)
    rec = record_episode(loaded, ds, split, question, level, max_actions)
    tr, agent = rec["trajectory"], rec["agent"]
    n = max(int(tr.n_actions), 1)
    real = tr.rgb[:n]
    files = {}
    ahead = None
    if agent.config.uses_mind:
        # imagined[t]: the code k actions on (or at the next planner step), after (m_t, a_t);
        # beneath it the frame really seen then
        ahead = info["ahead"] if "ahead" in info else trained_ahead(run)
        imagined = np.asarray(agent.mental_image(rec["params"], jnp.asarray(tr.imagined[:n])))
        files["mental_images"] = mental_image_grid(os.path.join(out_dir, f"mental_images_q{question}.png"), real,
                                                   imagined, planned=tr.planned[:n],
                                                   future=future_frames(real, ahead, n, planned=tr.planned[:n]),
                                                   row_labels=("real", "imagined",
                                                               "real next plan" if ahead is None else f"real t+{ahead}"))
    else:  # no imagination: the GIF's inset is the frame itself
        imagined = real
    files["gif"] = episode_gif_with_inset(os.path.join(out_dir, f"episode_q{question}.gif"), real, imagined,
                                          actions=tr.actions[:n])
    sp = ds[split]
    paths = {f"{info['variant'].upper()} ({info['nav_stage']})": tr.poses[: n + 1]}
    for name, other in (others or {}).items():
        o = record_episode(other, ds, split, question, level, max_actions)["trajectory"]
        paths[name] = o.poses[: max(int(o.n_actions), 1) + 1]
    q = sp.questions
    expert = _expert_from_spawn(q, question, level)
    house = generate_house(int(sp.house_seed[q["house"][question]]), ds.config.house_config)
    p = os.path.join(out_dir, f"topdown_q{question}.png")
    plot_episode_paths(house, p, expert=expert, agents=paths, target=q["target_pose"][question, :2],
                       title=f"{split} question {question} ({SPAWN_LEVELS[level]}): {sp.text[question]}")
    files["topdown"] = p
    return {"files": files, "question": sp.text[question], "answer": sp.answer_text[question],
            "metrics": rec["metrics"], "ahead": ahead}


def map_episode_pictures(run: str, question: int, out_dir: str, driver: str = "map", data: Optional[str] = None,
                         split: str = "test", level: int = 0, max_actions: int = EVAL_MAX_ACTIONS) -> dict:
    """Write map_q<Q>.gif (the frame and the map after each step), map_q<Q>.png (the map at four
    steps, with a legend) and topdown_q<Q>.png (the path on the house's plan) of the map navigator's
    episode on `question` (`mindjax.viz.mapview` for what each colour means)."""
    from mindjax.scenes.generator import generate_house
    from mindjax.viz import map_episode_gif, map_panels, map_raster, plot_episode_paths
    from mindjax.viz.mapview import crop_box

    info = load_agent(run, need_navigator=False)[2]
    ds = load_dataset(data or info["data"]) if (data or info["data"]) else None
    if ds is None:
        raise ValueError(f"{run!r} does not record its dataset; pass --data DIR")
    os.makedirs(out_dir, exist_ok=True)
    rec = record_map_episode(run, ds, split, question, level, driver, max_actions)
    tr = rec["trajectory"]
    n = max(int(tr.n_actions), 1)
    sp = ds[split]
    q = sp.questions
    h = int(q["house"][question])
    layers = jax.device_get(_map_layers(jax.tree.map(lambda x: jnp.asarray(x[:n]), tr.maps),
                                        jnp.asarray(tr.poses[1:n + 1])))
    origin, cell = np.asarray(sp.scenes["grid_origin"][h]), float(sp.scenes["cell_size"][h])
    ij = np.floor((tr.poses[:n + 1, :2] - origin) / cell).astype(int)
    goal = np.zeros(layers["free"].shape[1:], bool)
    gi, gj = np.floor((q["target_pose"][question, :2] - origin) / cell).astype(int)
    if 0 <= gi < goal.shape[0] and 0 <= gj < goal.shape[1]:
        goal[gi, gj] = True
    truth = np.asarray(sp.scenes["free"][h], bool)
    rows, cols = crop_box(truth)
    rasters = np.stack([map_raster({**{k: v[t] for k, v in layers.items()}, "truth": truth, "path": ij[:t + 2],
                                    "agent": _cell_mask(ij[t + 1], goal.shape), "goal": goal})[rows, cols] for t in range(n)])
    files = {"gif": map_episode_gif(os.path.join(out_dir, f"map_q{question}.gif"), tr.rgb[:n], rasters,
                                    actions=tr.actions[:n])}
    shown = sorted({max(0, min(n - 1, int(round(f * n)) - 1)) for f in (0.25, 0.5, 0.75, 1.0)})
    files["panels"] = map_panels(os.path.join(out_dir, f"map_q{question}.png"), rasters[shown],
                                 [f"after step {t + 1}" for t in shown])
    house = generate_house(int(sp.house_seed[h]), ds.config.house_config)
    expert = _expert_from_spawn(q, question, level)
    p = os.path.join(out_dir, f"topdown_q{question}.png")
    plot_episode_paths(house, p, expert=expert, agents={f"map navigator ({driver})": tr.poses[: n + 1]},
                       target=q["target_pose"][question, :2],
                       title=f"{split} question {question} ({SPAWN_LEVELS[level]}): {sp.text[question]}")
    files["topdown"] = p
    return {"files": files, "question": sp.text[question], "answer": sp.answer_text[question],
            "metrics": rec["metrics"], "driver": driver,
            "found_at_step": int(np.argmax(tr.found[:n])) if np.any(tr.found[:n]) else None}


def _expert_from_spawn(q, question: int, level: int) -> np.ndarray:
    """The expert path's poses of `question` from the pose nearest its `level` spawn on."""
    expert = q["expert_poses"][question][: int(q["n_actions"][question]) + 1]
    spawn = q["spawn_pose"][question, level]
    return expert[int(np.argmin(np.linalg.norm(expert[:, :2] - spawn[:2], axis=1))):]


def _cell_mask(ij, shape) -> np.ndarray:
    m = np.zeros(shape, bool)
    i, j = int(ij[0]), int(ij[1])
    m[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2] = True
    return m
