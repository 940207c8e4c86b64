"""Evaluation: the agent (or a scripted navigator) from every question's T-10/30/50 spawns.

    result = evaluate(agent, params, dataset, split="test", max_actions=100)
    result["aggregate"]["T-10"]["d_delta"], result["episodes"][...]

One jitted function runs a batch of episodes and returns their metrics (`evaluate_batch`):
greedy actions, the QA model called once, when the agent stops (or runs out of actions), on
the frames the agent itself saw. An episode whose spawn is missing (the expert path is too short
for that level) is invalid: counted as `n_invalid`, never averaged in.

The protocol is EmbodiedQA's (Das et al. 2018; its training/train_nav.py evaluation): spawns 10,
30 and 50 actions from the target location (before the question's expert path reaches the target's
position; the turns on the spot to the viewpoint's heading that follow are not counted, see
`mindjax.data.spawns.spawn_index`), greedy planner and controller,
at most 100 actions, the metrics of `mindjax.eval.metrics`. Where it departs: EmbodiedQA first
runs its planner along the expert path up to the spawn (teacher-forced, so the agent starts with
the path's history in its hidden state); here the agent starts fresh at the spawn, with only what
it sees itself, which is what behaviour cloning trains (`mindjax.train.bc`) and what an agent
dropped into a house has. Distances are geodesic on the navigation grid, as EmbodiedQA's are on
its occupancy grid.

Spawn headings (`spawn_heading`): "expert", the paper's protocol, faces the spawn along the expert's
way in (the heading its path has at that pose), so walking ahead already heads the right way and a
blind navigator scores well at T-10; "random" keeps the spawn's position and draws its heading
uniformly among the 40 of the agent's 9-degree turn lattice through the expert's heading, from the
evaluation's seed, the question and the level (so every navigator of one evaluation seed meets the
same headings, whatever the batch). It measures navigation from what the agent sees rather than
from where the spawn points it. The expert driver then first turns on the spot back to the expert's
heading (at most 20 turns, the shorter way), then walks its path.

An episode ends with the agent's stop or its last action. The episodes of a level stream through
`batch_size` slots, each slot starting the next episode as soon as its own has ended
(`mindjax.eval.stream`), so no step is spent on an episode that has ended.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.data.spawns import SPAWN_LEVELS
from mindjax.data.loader import Loader
from mindjax.data.storage import Dataset
from mindjax.data.questions import QUESTION_TYPES
from mindjax.actions import TURN_LEFT, TURN_RIGHT
from mindjax.eval.map_driver import MAP_DRIVERS, evaluate_map_batch, map_inputs
from mindjax.eval.stream import stream_episodes
from mindjax.eval.metrics import (
    DEFAULT_SUCCESS_RADIUS, METRIC_NAMES, accuracy_by_type, aggregate, check_success_radius, episode_metrics, in_room,
)
from mindjax.sim.camera import CameraConfig
from mindjax.sim.mapping import MapConfig
from mindjax.sim.env import EnvConfig, EQAEnv
from mindjax.train.agent import Agent
from mindjax.train.episodes import run_episodes, scripted_index, spawn_episodes
from mindjax.train.rewards import RewardConfig

EVAL_MAX_ACTIONS = 100  # EmbodiedQA's evaluation budget
EVAL_BATCH = 64  # slots stepped together: wide enough to amortise each step's dispatch on a CPU
SPAWN_HEADINGS = ("expert", "random")
HEADING_TURNS = 40  # 360 / 9 degrees: the headings the agent's turns reach from one heading
_HEADING_STREAM = 0x4EAD  # the random headings' key stream, apart from the random walker's


def check_spawn_heading(spawn_heading: str) -> str:
    if spawn_heading not in SPAWN_HEADINGS:
        raise ValueError(f"spawn_heading must be one of {list(SPAWN_HEADINGS)} (got {spawn_heading!r})")
    return spawn_heading


def random_heading_turns(seed: int, question, level):
    """(B,) int in [0, 40): the random-heading protocol's spawn heading, in 9-degree left turns from
    the expert's, for questions `question` (B,) at levels `level` (B,) of an evaluation with `seed`."""
    key = jax.random.fold_in(jax.random.key(seed), _HEADING_STREAM)

    def one(q, lv):
        return jax.random.randint(jax.random.fold_in(jax.random.fold_in(key, q), lv), (), 0, HEADING_TURNS)

    return jax.vmap(one)(jnp.asarray(question, jnp.int32), jnp.asarray(level, jnp.int32))


def turn_spawns(eps, turns):
    """Episodes `eps` with each spawn turned `turns` (B,) 9-degree steps left, and the expert's
    actions prefixed with the turns back to its heading (right, or left past half a circle)."""
    step = 2 * jnp.pi / HEADING_TURNS
    yaw = eps.start_pose[:, 2] + turns.astype(jnp.float32) * step
    back = jnp.where(turns <= HEADING_TURNS // 2, turns, HEADING_TURNS - turns)
    turn = jnp.where(turns <= HEADING_TURNS // 2, TURN_RIGHT, TURN_LEFT)
    L = eps.expert_actions.shape[1]
    at = jnp.arange(L + HEADING_TURNS // 2)[None] - back[:, None]
    tail = jnp.take_along_axis(eps.expert_actions, jnp.clip(at, 0, L - 1), axis=1)
    expert = jnp.where(at < 0, turn[:, None], jnp.where(at < L, tail, -1)).astype(jnp.int32)
    start = eps.start_pose.at[:, 2].set(jnp.arctan2(jnp.sin(yaw), jnp.cos(yaw)))
    return eps.replace(start_pose=start, expert_actions=expert)


def evaluate_batch(agent: Agent, env: EQAEnv, params, key, batch, room, level, driver: str = "agent",
                   record: bool = False, success_radius: float = DEFAULT_SUCCESS_RADIUS, turns=None):
    """Metrics (`mindjax.eval.metrics.METRIC_NAMES`, each (B,)) of one batch of episodes from
    spawn `level` (B,), plus `valid`, the answer's `logits` (B, A) and, with `record`, the trajectory.
    `turns` (B,) int: spawn headings in 9-degree left turns from the expert's (None: the expert's;
    `random_heading_turns` draws the random-heading protocol's). The scripted drivers (expert, random,
    forward) share one compiled program: the driver is one of its inputs."""
    i = scripted_index(driver)
    which = None if i is None else jnp.int32(i)
    turns = jnp.zeros(level.shape, jnp.int32) if turns is None else jnp.asarray(turns, jnp.int32)
    return _evaluate_batch(agent, env, params, key, batch, room, level, which, turns, record,
                           check_success_radius(success_radius))


@functools.partial(jax.jit, static_argnames=("agent", "env", "record", "success_radius"))
def _evaluate_batch(agent, env, params, key, batch, room, level, which, turns, record, success_radius):
    eps = turn_spawns(spawn_episodes(batch, level, room), turns)
    traj = run_episodes(agent, env, params, key, eps, rewards=RewardConfig(use_planned=False), greedy=True,
                        driver="agent" if which is None else which, record_frames=record)
    xy = jnp.swapaxes(traj.poses[..., :2], 0, 1)  # (B, T + 1, 2)
    inside = jax.vmap(in_room)(eps.scene.room_rect, eps.room, xy)
    m = episode_metrics(jnp.swapaxes(traj.dist, 0, 1), traj.n_actions, traj.stopped, inside, traj.final_logits,
                        eps.answer, xy, success_radius)
    out = {"metrics": m, "valid": eps.valid, "logits": traj.final_logits}
    if record:
        out["trajectory"] = traj
    return out


def evaluate(agent: Agent, params, dataset: Dataset, split: str = "test", max_actions: int = EVAL_MAX_ACTIONS,
             batch_size: int = EVAL_BATCH, seed: int = 0, driver: str = "agent", levels=(0, 1, 2),
             progress: bool = False, limit: int | None = None, success_radius: float = DEFAULT_SUCCESS_RADIUS,
             spawn_heading: str = "expert", stream: bool = True, map_config=None) -> dict:
    """Every question of `split` (or `limit` of them, `evaluated_questions`) from each spawn level
    in `levels`, with the spawn headings of `spawn_heading` ("expert" | "random", see the module
    docstring): per-episode metrics and the aggregates of `mindjax.eval.metrics.aggregate` (plain
    means over valid episodes). With `stream` (the default) the episodes of a level run through
    `batch_size` slots that each start the next episode once theirs has ended
    (`mindjax.eval.stream`); without, in lockstep batches of `batch_size` stepped to the action
    limit (the same per-episode metrics for a deterministic navigator; the random walker draws
    other walks). `driver`: "agent" (the agent's planner and controller), a scripted walker
    ("expert", "random", "forward") or the map navigator ("map", "map-truth":
    `mindjax.eval.map_driver`, always in lockstep batches; `map_config` a `mindjax.sim.mapping.MapConfig`,
    None for its defaults), each answered by the agent's QA model."""
    success_radius = check_success_radius(success_radius)
    check_spawn_heading(spawn_heading)
    s = agent.config.image_size
    env = EQAEnv(EnvConfig(camera=CameraConfig(width=s, height=s), max_actions=max_actions))
    loader = Loader(dataset, split, batch_size, target_fields=True)
    idx_all = evaluated_questions(loader.indices, limit)
    map_classes = None
    if driver in MAP_DRIVERS:  # lockstep batches: the streaming slots carry the agent's state, not a map
        stream, which = False, None
        target_class, box_class = map_inputs(dataset, split, idx_all)
        map_classes = dict(zip(idx_all.tolist(), zip(target_class, box_class)))
    else:
        which = scripted_index(driver)
        which = None if which is None else jnp.int32(which)
    per, lev, val, qidx = {k: [] for k in METRIC_NAMES}, [], [], []
    key = jax.random.key(seed)
    if stream:  # one call per level, the longest first (every call is the same program)
        work = [(lv, idx_all) for lv in sorted(levels, reverse=True)]
    else:
        work = [(lv, idx_all[i:i + batch_size]) for lv in levels for i in range(0, len(idx_all), batch_size)]
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=len(work), desc=f"eval {split}", unit="level" if stream else "batch")
    for i, (lv, idx) in enumerate(work):
        n = len(idx)
        size = n if stream else batch_size
        pad = np.r_[idx, np.resize(idx, size - n)].astype(np.int32)
        lvs = jnp.full((size,), lv, jnp.int32)
        turns = random_heading_turns(seed, pad, lvs) if spawn_heading == "random" else None
        batch = loader.batch(pad, np.arange(size) < n)
        room = jnp.asarray(dataset[split].questions["room"][pad])
        if map_classes is not None:
            eps = turn_spawns(spawn_episodes(batch, lvs, room), jnp.zeros(size, jnp.int32) if turns is None else turns)
            tc, bc = (np.stack(v) for v in zip(*(map_classes[int(j)] for j in pad)))
            out = evaluate_map_batch(agent, env, params, jax.random.fold_in(key, i), eps, tc, bc, driver,
                                     success_radius, map_config or MapConfig())
        elif stream:
            eps = turn_spawns(spawn_episodes(batch, lvs, room), jnp.zeros(size, jnp.int32) if turns is None else turns)
            out = stream_episodes(agent, env, params, jax.random.fold_in(key, lv), eps, which, batch_size,
                                  success_radius)
        else:
            out = evaluate_batch(agent, env, params, jax.random.fold_in(key, i), batch, room, lvs, driver=driver,
                                 success_radius=success_radius, turns=turns)
        out = jax.device_get(out)
        for k in METRIC_NAMES:
            per[k].append(np.asarray(out["metrics"][k])[:n])
        val.append(np.asarray(out["valid"])[:n])
        lev.append(np.full(n, lv, np.int32))
        qidx.append(idx)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    order = np.lexsort((np.concatenate(qidx), np.concatenate(lev)))  # level-major, then the split's order
    lev, val, qidx = [np.concatenate(lev)[order]], [np.concatenate(val)[order]], [np.concatenate(qidx)[order]]
    per = {k: [np.concatenate(v)[order]] for k, v in per.items()}
    per = {k: np.concatenate(v) if v else np.zeros(0, np.float32) for k, v in per.items()}
    level = np.concatenate(lev) if lev else np.zeros(0, np.int32)
    valid = np.concatenate(val) if val else np.zeros(0, bool)
    question = np.concatenate(qidx) if qidx else np.zeros(0, np.int32)
    qtype = dataset[split].questions["type"][question].astype(np.int32)
    episodes = [{"question": int(q), "level": SPAWN_LEVELS[int(lv)], "type": QUESTION_TYPES[int(t)], "valid": bool(v),
                 **{k: float(per[k][j]) for k in METRIC_NAMES}}
                for j, (q, lv, t, v) in enumerate(zip(question, level, qtype, valid))]
    return {"split": split, "driver": driver, "max_actions": max_actions, "success_radius": success_radius,
            "spawn_heading": spawn_heading, "seed": seed, "aggregate": aggregate(per, level, valid),
            "by_type": accuracy_by_type(per["accuracy"], qtype, level, valid, chance_accuracy(dataset), QUESTION_TYPES),
            "episodes": episodes}


def evaluated_questions(indices, limit: int | None = None) -> np.ndarray:
    """The questions an evaluation with `limit` runs: all of `indices` (a split's selected questions,
    in order), or `limit` of them evenly spaced over it. A split's questions are stored house by
    house, so the first `limit` would cover only a few of its houses (the small preset's first 100
    test questions: 6 of its 20)."""
    indices = np.asarray(indices)
    if limit is not None and limit < 1:
        raise ValueError(f"limit must be a positive number of questions (got {limit})")
    if limit is None or limit >= len(indices):
        return indices
    return indices[np.linspace(0, len(indices) - 1, limit).round().astype(np.int64)]


def chance_accuracy(dataset: Dataset) -> dict:
    """{type: 1/k}: each question type's chance accuracy, as `mindjax data stats` reports it."""
    which = "balanced" if dataset.config.balance else "unbalanced"
    return {t: dataset.report["blindfold"][which][t]["chance"] for t in QUESTION_TYPES}


# models the answer itself never reads: a scripted driver (expert, random, forward) needs no trained
# navigator, so an evaluation of the answerer alone can run before any navigation stage
_DRIVER_ONLY = ("navigator", "question", "vae", "imagery")


def load_agent(run: str, nav_stage: str | None = None, need_navigator: bool = True,
               models: tuple[str, ...] | None = None, zero_imagination: bool = False) -> tuple[Agent, dict, dict]:
    """(agent, params, info) of a run folder: every model the variant uses, each from the stage that
    trained it (in this run, or in the run it took pretrained models from). The navigator comes from
    `nav_stage`, or the first finished of NAV_STAGES (a2c, reinforce, dagger, bc). With `need_navigator=False` (a
    scripted driver), a run with no finished navigation stage is evaluated too: the models only the
    agent's own navigation reads (navigator, question, vae, imagery) that no stage has trained are
    freshly initialised, and named in info["untrained"]. With `models`, only those are loaded, each
    from a finished stage (none freshly initialised; no navigation stage needed unless a navigator
    model is named). `zero_imagination`: a MIND run's agent whose planner reads zeros for its
    imagination (`Agent.zero_imagination`). info: {"nav_stage", "data", "variant", "untrained"}."""
    import json
    import os

    import jax

    from mindjax.train.agent import AgentConfig
    from mindjax.train.checkpoint import config_from_dict
    from mindjax.train.config import TrainConfig
    from mindjax.train.loop import camera_for
    from mindjax.train.restore import load_stage_params
    from mindjax.train.registry import NAV_STAGES, PRODUCERS

    cfg_path = os.path.join(run, "config.json")
    if not os.path.isfile(cfg_path):
        raise ValueError(f"{run!r} is not a run folder (no config.json)")
    with open(cfg_path) as f:
        agent_cfg = config_from_dict(AgentConfig, json.load(f)["agent"])
    summary_path = os.path.join(run, "summary.json")
    summary = json.load(open(summary_path)) if os.path.isfile(summary_path) else {}
    cfg = TrainConfig(agent=agent_cfg)
    camera = camera_for(agent_cfg)
    roots = [os.path.abspath(run)]  # and, through load_stage_params, the runs it took models from
    explicit = models is not None
    if explicit:
        need_navigator = bool({"navigator", "question"} & set(models))
    if nav_stage is None:
        nav_stage = next((s for s in NAV_STAGES if s in summary), None)
        if nav_stage is None and need_navigator:
            raise ValueError(f"{run!r}: no navigation stage has finished ({', '.join(NAV_STAGES)}); train bc first "
                             f"(or evaluate the answerer alone with --driver expert)")
    elif nav_stage not in summary:
        raise ValueError(f"{run!r}: stage {nav_stage!r} has not finished (finished: {sorted(summary)})")
    uses = agent_cfg.models
    if models is None:
        models = uses
    elif set(models) - set(uses):
        raise ValueError(f"{run!r}: the run's variant {agent_cfg.variant!r} has no "
                         f"{' or '.join(repr(m) for m in models if m not in uses)} model (it uses {', '.join(uses)})")
    if zero_imagination and not agent_cfg.uses_mind:
        raise ValueError(f"{run!r}: --zero-imagination needs a MIND run (this run's variant is {agent_cfg.variant!r})")
    agent = Agent(agent_cfg, zero_imagination=zero_imagination)
    params, untrained = {}, []
    for m in models:
        producers = ((nav_stage,) if nav_stage else ()) if m in ("navigator", "question") else PRODUCERS[m]
        for p in producers:
            got = load_stage_params(roots, p, cfg, camera, (m,))
            if got:
                params.update(got)
                break
        else:
            if explicit or need_navigator or m not in _DRIVER_ONLY:
                raise ValueError(f"{run!r}: no finished stage holds the {m!r} parameters: train "
                                 f"{' / '.join(PRODUCERS[m])} first (`mindjax train {PRODUCERS[m][-1]}`)")
            params.update(agent.init(jax.random.key(0), (m,)))
            untrained.append(m)
    data = next((summary[s].get("data") for s in ((nav_stage,) if nav_stage else ()) + ("qa", "perception")
                 + tuple(summary) if s in summary and summary[s].get("data")), None)
    return agent, params, {"nav_stage": nav_stage, "data": data, "variant": agent_cfg.variant, "untrained": untrained}


def resolve_agent(source, nav_stage: str | None = None) -> tuple[Agent, dict, dict]:
    """(agent, params, info) of `source`: a run folder (`load_agent(source, nav_stage)`), or an
    agent already loaded as such a triple (`mindjax.load_pretrained`'s), handed back as it is."""
    if isinstance(source, tuple):
        if nav_stage is not None and nav_stage != source[2].get("nav_stage"):
            raise ValueError(f"the loaded agent's navigator is its {source[2].get('nav_stage')!r} one, not {nav_stage!r}")
        return source
    return load_agent(source, nav_stage)


def fresh_eval_paths(run: str, base: str) -> tuple[str, str]:
    """RUN/eval/BASE[-N].json and .md for the first N that names neither file (N from 2)."""
    import os

    folder = os.path.join(run, "eval")
    os.makedirs(folder, exist_ok=True)
    name, k = base, 1
    while os.path.exists(os.path.join(folder, name + ".json")) or os.path.exists(os.path.join(folder, name + ".md")):
        k += 1
        name = f"{base}-{k}"
    return os.path.join(folder, name + ".json"), os.path.join(folder, name + ".md")


def write_eval(run: str, result: dict) -> tuple[str, str]:
    """Write `result` as RUN/eval/<split>-<nav stage>-<driver>[-zero-imagination][-N].json and .md
    (never overwriting)."""
    import json

    from mindjax.eval.metrics import by_type_markdown, to_markdown

    zeroed = "-zero-imagination" if result.get("zero_imagination") else ""
    jp, mp = fresh_eval_paths(run, f"{result['split']}-{result.get('nav_stage') or 'no-navigator'}-{result['driver']}{zeroed}")
    with open(jp, "w") as f:
        json.dump(result, f, indent=1, sort_keys=True)
    title = (f"# {result.get('variant', '')} {result.get('nav_stage', '')}{', imagination zeroed' if zeroed else ''} "
             f"on {result['split']} (driver {result['driver']}, max {result['max_actions']} actions)\n\n")
    with open(mp, "w") as f:
        f.write(title + to_markdown(result["aggregate"]) + "\n")
        if "by_type" in result:
            f.write("\nQA accuracy per question type (chance):\n\n" + by_type_markdown(result["by_type"]) + "\n")
    return jp, mp
