"""The map navigator (`mindjax.sim.mapping`) as an evaluation driver, beside the agent and the
scripted walkers:

    evaluate(agent, params, dataset, driver="map")        # the perception model's segmentation
    evaluate(agent, params, dataset, driver="map-truth")  # the camera's true segmentation

It learns nothing about navigation; what it reads of a trained run is the perception model (its
semantic head, for "map", and its features, the answerer's input) and the QA model, which answers
from the features of the last `qa.num_frames` frames the navigator saw, as behind every other
driver. Spawns, spawn headings and metrics are the evaluation's own (`mindjax.eval.evaluate`).

It needs two things the dataset does not store: each question's object class (the kind its words
name, `mapping.target_class_of`) and, for "map-truth", each box's semantic class
(`mindjax.models.perception.box_classes`); both come from the houses, regenerated once from their
seeds (`map_inputs`). Its episodes run in lockstep batches to the action limit (the streaming
evaluation's slots carry the agent's state, not the map's).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.eval.metrics import episode_metrics, in_room
from mindjax.sim import mapping
from mindjax.sim.env import Episode, EQAEnv
from mindjax.train.agent import Agent
from mindjax.train.episodes import recent_frames

MAP_DRIVERS = {"map": "predicted", "map-truth": "true"}  # driver -> mapping.map_rollout's segmentation


def map_inputs(dataset, split: str, questions) -> tuple[np.ndarray, np.ndarray]:
    """(target_class (N,), box_class (N, max_boxes)) int32 of `questions` (indices into the
    split): each question's object class and its house's box classes, from the houses regenerated
    from their seeds (once per house)."""
    from mindjax.models.perception import box_classes
    from mindjax.scenes.generator import generate_house

    sp = dataset[split]
    q = sp.questions
    questions = np.asarray(questions, np.int64)
    mb = sp.scenes["box_center"].shape[1]
    hc = dataset.config.house_config
    houses = {int(h): generate_house(int(sp.house_seed[h]), hc) for h in np.unique(q["house"][questions])}
    box = {h: box_classes(house, mb) for h, house in houses.items()}
    target = np.array([mapping.target_class_of(houses[int(q["house"][i])], q["referent"][i]) for i in questions],
                      np.int32)
    boxes = np.stack([box[int(q["house"][i])] for i in questions]) if len(questions) else np.zeros((0, mb), np.int32)
    return target, boxes.astype(np.int32)


def evaluate_map_batch(agent: Agent, env: EQAEnv, params, key, eps, target_class, box_class, driver: str,
                       success_radius: float, config: mapping.MapConfig = mapping.MapConfig(),
                       record: bool = False) -> dict:
    """What `mindjax.eval.evaluate.evaluate_batch` returns ({"metrics", "valid", "logits"}, with
    `record` also "trajectory", a `mapping.MapTrajectory` with frames and the map after every
    step) for episodes `eps`
    (EpisodeSpecs, spawns already turned) driven by the map navigator `driver` ("map" | "map-truth")."""
    if driver not in MAP_DRIVERS:
        raise ValueError(f"driver must be one of {list(MAP_DRIVERS)} (got {driver!r})")
    traj = mapping.map_rollout(env, eps.scene, Episode(eps.start_pose, eps.target_xy, eps.distance),
                               jnp.asarray(target_class, jnp.int32), jnp.asarray(box_class, jnp.int32), key, config,
                               MAP_DRIVERS[driver], agent.perception, params["perception"], record_frames=record,
                               record_maps=record)
    out = _metrics(agent, params, eps, traj, success_radius)
    if record:
        out["trajectory"] = traj
    return out


@functools.partial(jax.jit, static_argnames=("agent", "success_radius"))
def _metrics(agent, params, eps, traj, success_radius):
    B = traj.done.shape[1]
    ended = jnp.any(traj.done, 0)
    last = jnp.where(ended, jnp.argmax(traj.done, axis=0), traj.done.shape[0] - 1)
    frames, fmask = recent_frames(traj.features, last, jnp.arange(B), agent.config.qa.num_frames)
    logits = agent.qa.answer(params["qa"], frames, fmask, eps.tokens, eps.token_mask)
    xy = jnp.swapaxes(traj.poses[..., :2], 0, 1)  # (B, T + 1, 2)
    inside = jax.vmap(in_room)(eps.scene.room_rect, eps.room, xy)
    m = episode_metrics(jnp.swapaxes(traj.dist, 0, 1), traj.n_actions, traj.stopped, inside, logits, eps.answer, xy,
                        success_radius)
    return {"metrics": m, "valid": eps.valid, "logits": logits}
