"""Pictures of one evaluated episode: what the agent saw beside what it imagined and the frame it
really saw at the step it imagined, a GIF with the imagined subgoal inset, and the top-down paths of several agents with the expert's (Figure 7).

    episode_pictures(run, question, out_dir, data=None, split="test", level=0, others={"PACMAN": run2})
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
from mindjax.eval.evaluate import EVAL_MAX_ACTIONS, evaluate_batch, load_agent
from mindjax.sim.camera import CameraConfig
from mindjax.sim.env import EnvConfig, EQAEnv


def record_episode(run: str, ds: Dataset, split: str, question: int, level: int = 0,
                   max_actions: int = EVAL_MAX_ACTIONS, seed: int = 0) -> dict:
    """One greedy episode of a run's agent on `question` (an index into the split's questions)
    from spawn `level`: the Trajectory of batch item 0, the agent and its params, the metrics."""
    agent, params, info = load_agent(run)
    sp = ds[split]
    if not 0 <= question < len(sp.questions["type"]):
        raise ValueError(f"--question: {question} is not a question index of the {split!r} split "
                         f"(0..{len(sp.questions['type']) - 1})")
    if not bool(sp.questions["spawn_valid"][question, level]):
        raise ValueError(f"question {question} of {split!r} has no {SPAWN_LEVELS[level]} spawn (its path is too short)")
    batch = Loader(ds, split, 1).batch(np.array([question], np.int32))
    s = agent.config.image_size
    env = EQAEnv(EnvConfig(camera=CameraConfig(width=s, height=s), max_actions=max_actions))
    out = jax.device_get(evaluate_batch(agent, env, params, jax.random.key(seed), batch,
                                        jnp.asarray(sp.questions["room"][[question]]),
                                        jnp.full((1,), level, jnp.int32), record=True))
    traj = jax.tree.map(lambda x: np.asarray(x)[:, 0] if np.ndim(x) >= 2 else np.asarray(x)[0], out["trajectory"])
    return {"agent": agent, "params": params, "info": info, "trajectory": traj,
            "metrics": {k: float(np.asarray(v)[0]) for k, v in out["metrics"].items()}}


def episode_pictures(run: str, question: int, out_dir: str, data: Optional[str] = None, split: str = "test",
                     level: int = 0, others: Optional[dict] = None, max_actions: int = EVAL_MAX_ACTIONS) -> dict:
    """Write mental_images_q<Q>.png (MIND runs), episode_q<Q>.gif and topdown_q<Q>.png into
    out_dir; `others` maps a legend name to another run whose path is drawn on the same map."""
    from mindjax.scenes.generator import generate_house
    from mindjax.eval.imagery import trained_ahead
    from mindjax.viz import episode_gif_with_inset, future_frames, mental_image_grid, plot_episode_paths

    info = load_agent(run)[2]
    ds = load_dataset(data or info["data"]) if (data or info["data"]) else None
    if ds is None:
        raise ValueError(f"{run!r} does not record its dataset; pass --data DIR")
    os.makedirs(out_dir, exist_ok=True)
    rec = record_episode(run, ds, split, question, level, max_actions)
    tr, agent = rec["trajectory"], rec["agent"]
    n = max(int(tr.n_actions), 1)
    real = tr.rgb[:n]
    files = {}
    ahead = None
    if agent.config.uses_mind:
        # imagined[t]: the code k actions on (or at the next planner step), after (m_t, a_t);
        # beneath it the frame really seen then
        ahead = trained_ahead(run)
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
    expert = q["expert_poses"][question][: int(q["n_actions"][question]) + 1]
    spawn = q["spawn_pose"][question, level]
    expert = expert[int(np.argmin(np.linalg.norm(expert[:, :2] - spawn[:2], axis=1))):]
    house = generate_house(int(sp.house_seed[q["house"][question]]), ds.config.house_config)
    p = os.path.join(out_dir, f"topdown_q{question}.png")
    plot_episode_paths(house, p, expert=expert, agents=paths, target=q["target_pose"][question, :2],
                       title=f"{split} question {question} ({SPAWN_LEVELS[level]}): {sp.text[question]}")
    files["topdown"] = p
    return {"files": files, "question": sp.text[question], "answer": sp.answer_text[question],
            "metrics": rec["metrics"], "ahead": ahead}
