"""Episodes of the whole agent in a batch of houses: one `lax.scan` over `env.step` and `Agent.act`.

    traj = run_episodes(agent, env, params, key, episodes, rewards=RewardConfig(), greedy=False)

A batch of B episodes (different houses, questions and spawns) is stepped in lockstep for
`env.config.max_actions` steps; an episode that has ended stays frozen (its later steps are
inactive, `traj.active` is False there). The agent's answer is the QA model's, called once
after the scan on the frames the agent held when it stopped (or ran out of actions). The same
function drives the a2c and reinforce stages (sampling) and evaluation (greedy), and a scripted navigator
(`driver="expert"`, the dataset's expert: its stored minimum-action path from the spawn on, to
the viewpoint's position and heading, then stop; `"random"`; `"forward"`) can take the navigator's place.

Rewards per step (paper Sec. 4.4; each switched by RewardConfig):
  r_p  progressive: the env's geodesic Dist(s_t) - Dist(s_t+1)
  r_m  planned (MIND only, at planner steps): P(o* | 4 frames + M_t) - P(o* | 5 frames),
       computed after the scan from the recorded features and imagined codes, at the planner
       steps only, batched (`rollout_planned_rewards`)
  r_f  final, at the episode's last step: 1 + lambda_f * max(N_max - n, 0) if the answer is right
An episode that runs out of actions ends there too (the agent answers then): N_max is part of
the task, so the last step is terminal for the advantage estimates, never bootstrapped.
"""

from __future__ import annotations

from typing import Optional

import flax.struct
import jax
import jax.numpy as jnp

from mindjax.data.spawns import spawn_index
from mindjax.data.loader import Batch
from mindjax.actions import FORWARD, STOP, TURN_RIGHT
from mindjax.sim.env import Episode, EQAEnv, make_episode
from mindjax.sim.expert import corrective_action, plan_action
from mindjax.train.agent import Agent
from mindjax.train.rewards import RewardConfig, final_reward, planned_reward, progressive_reward
from mindjax.train.stage import masked_mean

DRIVERS = ("agent", "expert", "random", "forward")
SCRIPTED = DRIVERS[1:]  # the navigators that take the agent's place (run_episodes' `driver` may index them)


@flax.struct.dataclass
class EpisodeSpecs:
    """B episodes to run: each a house, a spawn, a target and a question."""

    scene: object  # SceneArrays (B, ...)
    start_pose: jax.Array  # (B, 3)
    target_xy: jax.Array  # (B, 2)
    target_yaw: jax.Array  # (B,) heading of the target viewpoint
    expert_actions: jax.Array  # (B, L) the dataset's expert actions from the spawn on (its stop, then -1)
    tokens: jax.Array  # (B, L)
    token_mask: jax.Array  # (B, L)
    answer: jax.Array  # (B,)
    room: jax.Array  # (B,) the target's room index in its house (-1: none)
    valid: jax.Array  # (B,) bool
    distance: Optional[jax.Array] = None  # (B, G, G) the targets' distance fields (None: solved by the rollout)


def spawn_episodes(batch: Batch, level, room=None) -> EpisodeSpecs:
    """Episodes from a loader Batch, starting at spawn `level` (B,) int (0 T-10, 1 T-30, 2 T-50).
    An item whose spawn at that level is missing (its path is too short) is not valid."""
    level = jnp.asarray(level, jnp.int32)
    # the expert's actions from the spawn's pose index on
    n = jnp.sum(batch.action_mask, axis=1)
    L = batch.actions.shape[1]
    first = jnp.take_along_axis(spawn_index(batch.actions, n), level[:, None], axis=1)
    at = first + jnp.arange(L)[None]
    tail = jnp.take_along_axis(batch.actions, jnp.clip(at, 0, L - 1), axis=1)
    expert = jnp.where((at >= 0) & (at < n[:, None]), tail, -1).astype(jnp.int32)
    start = jnp.take_along_axis(batch.spawn_pose, level[:, None, None], axis=1)[:, 0]
    ok = jnp.take_along_axis(batch.spawn_valid, level[:, None], axis=1)[:, 0]
    room = jnp.full(level.shape, -1, jnp.int32) if room is None else jnp.asarray(room, jnp.int32)
    return EpisodeSpecs(scene=batch.scene, start_pose=start, target_xy=batch.target_pose[:, :2],
                    target_yaw=batch.target_pose[:, 2], expert_actions=expert, tokens=batch.tokens,
                    token_mask=batch.token_mask, answer=batch.answer, room=room, valid=batch.valid & ok,
                    distance=batch.target_distance)


def sample_levels(key, batch: Batch, allowed: tuple[int, ...]):
    """A spawn level per item, uniform among the `allowed` levels valid for it (the first allowed
    level when none is)."""
    allowed_mask = jnp.zeros(3, bool).at[jnp.asarray(allowed)].set(True)
    ok = batch.spawn_valid & allowed_mask[None]
    g = jax.random.gumbel(key, ok.shape)
    pick = jnp.argmax(jnp.where(ok, g, -jnp.inf), axis=1)
    return jnp.where(jnp.any(ok, 1), pick, allowed[0]).astype(jnp.int32)


@flax.struct.dataclass
class Trajectory:
    features: jax.Array  # (T, B, F) perception features of the frame seen at step t
    minds: jax.Array  # (T, B, H) imagery hidden state the planner read
    actions: jax.Array  # (T, B) int32
    planned: jax.Array  # (T, B) bool: the planner chose the action
    active: jax.Array  # (T, B) bool: the episode was running at step t
    done: jax.Array  # (T, B) bool: the episode ended with this step
    r_p: jax.Array  # (T, B)
    r_m: jax.Array  # (T, B)
    r_f: jax.Array  # (T, B): the final reward, at the last step
    values: jax.Array  # (T, B) the critic's value during the rollout
    poses: jax.Array  # (T + 1, B, 3)
    dist: jax.Array  # (T + 1, B) geodesic distance to the target
    imagined: jax.Array  # (T, B, D) imagined codes (zeros unless MIND)
    final_logits: jax.Array  # (B, A) the answer
    n_actions: jax.Array  # (B,) actions taken
    stopped: jax.Array  # (B,) bool: ended by the agent's own stop
    correct: jax.Array  # (B,) bool
    rgb: Optional[jax.Array] = None  # (T, B, S, S, 3) when recorded
    labels: Optional[jax.Array] = None  # (T, B) int32: `corrective_action` at each step's state, when asked

    @property
    def rewards(self) -> jax.Array:
        return self.r_p + self.r_m + self.r_f


def run_episodes(agent: Agent, env: EQAEnv, params: dict, key, episodes: EpisodeSpecs,
                 rewards: RewardConfig = RewardConfig(), greedy: bool = False, driver="agent",
                 record_frames: bool = False, p_stop: float = 0.05, corrective: bool = False) -> Trajectory:
    """Roll out B episodes for env.config.max_actions steps (see the module docstring). `driver`:
    one of DRIVERS, or an int array, the index of a scripted driver in SCRIPTED: then it may be
    traced, and one compiled program serves every scripted driver. With `corrective`, the
    trajectory's `labels` hold the corrective walker's action at each step's state
    (`mindjax.sim.expert.corrective_action` on the env's distance field; DAgger's labels)."""
    scripted = scripted_index(driver) if isinstance(driver, str) else driver
    T = env.config.max_actions
    B = episodes.start_pose.shape[0]
    # r_m is computed unless it cannot be paid (no MIND, a scripted driver) or is switched off by a
    # constant; a traced switch (the RL stages' input) gates its computation at run time instead
    planned_on = rewards.use_planned is not False and agent.config.uses_mind and scripted is None

    k_reset, k_run = jax.random.split(key)
    if episodes.distance is None:  # solved here, at ~6 ms an episode (mindjax.data.targets solves them once)
        ep = jax.vmap(make_episode)(episodes.scene, episodes.start_pose, episodes.target_xy)
    else:
        ep = Episode(jnp.asarray(episodes.start_pose, jnp.float32), jnp.asarray(episodes.target_xy, jnp.float32),
                     episodes.distance)
    state = jax.vmap(env.reset)(jax.random.split(k_reset, B), episodes.scene, ep)
    q = agent.encode_question(params, episodes.tokens, episodes.token_mask)

    def body(carry, k):
        st, ac = carry
        k_act, k_drv = jax.random.split(k)
        active = ~st.done
        action = None if scripted is None else scripted_actions(scripted, episodes, st.info["steps"], k_drv, p_stop)
        ac, out = agent.act(params, k_act, ac, agent.view(st.obs), q, greedy=greedy, action=action)
        nxt = jax.vmap(env.step)(st, out.action)
        done = nxt.done & active
        # r_p: the geodesic progress of this step (the env's reward), 0 once the episode has ended
        r_p = progressive_reward(jnp.where(active, st.info["dist_to_target"], nxt.info["dist_to_target"]),
                                 nxt.info["dist_to_target"], rewards)
        rec = dict(features=out.features, minds=out.mind, actions=out.action, planned=out.policy.planned & active,
                   active=active, done=done, r_p=r_p,
                   values=out.policy.value, poses=nxt.pose, dist=nxt.info["dist_to_target"], imagined=out.imagined,
                   stopped=nxt.info["terminated"] & active, steps=nxt.info["steps"])
        if record_frames:
            rec["rgb"] = st.obs.rgb
        if corrective:
            rec["labels"] = jax.vmap(corrective_action)(episodes.scene.free, st.target, episodes.target_yaw, st.pose)
        return (nxt, ac), rec

    init = (state, agent.initial_carry((B,)))
    _, rec = jax.lax.scan(body, init, jax.random.split(k_run, T))
    n = jnp.max(jnp.where(rec["active"], rec["steps"], 0), axis=0)
    stopped = jnp.any(rec["stopped"], axis=0)
    # the answer: the QA model on the frames the agent held when its episode ended (zeros if it never did)
    ended = jnp.any(rec["done"], axis=0)
    frames, fmask = recent_frames(rec["features"], jnp.argmax(rec["done"], axis=0), jnp.arange(B),
                                  agent.config.qa.num_frames)
    final_logits = jnp.where(ended[:, None], agent.qa.answer(params["qa"], frames, fmask, episodes.tokens,
                                                             episodes.token_mask), 0.0)
    correct = jnp.argmax(final_logits, -1) == episodes.answer
    r_m = (rollout_planned_rewards(agent, params, rec["features"], rec["imagined"], rec["planned"], episodes.tokens,
                           episodes.token_mask, episodes.answer, rewards)
           if planned_on else jnp.zeros((T, B), jnp.float32))
    r_f = jnp.where(rec["done"], final_reward(correct, n, rewards)[None], 0.0)
    return Trajectory(
        features=rec["features"], minds=rec["minds"], actions=rec["actions"], planned=rec["planned"],
        active=rec["active"], done=rec["done"], r_p=rec["r_p"], r_m=r_m, r_f=r_f,
        values=rec["values"], poses=jnp.concatenate([state.pose[None], rec["poses"]], 0),
        dist=jnp.concatenate([state.info["dist_to_target"][None], rec["dist"]], 0), imagined=rec["imagined"],
        final_logits=final_logits, n_actions=n, stopped=stopped, correct=correct, rgb=rec.get("rgb"),
        labels=rec.get("labels"))


def scripted_index(driver: str):
    """None for "agent", else the index of the scripted driver in SCRIPTED (a ValueError naming the
    choices for any other name)."""
    if driver not in DRIVERS:
        raise ValueError(f"driver must be one of {list(DRIVERS)} (got {driver!r})")
    return None if driver == "agent" else SCRIPTED.index(driver)


def scripted_actions(which, episodes: EpisodeSpecs, steps, key, p_stop: float = 0.05) -> jax.Array:
    """(B,) the actions of scripted driver SCRIPTED[which] (`which` may be traced) at step `steps`
    (B,): "expert", the dataset's expert path from the spawn (stop once it has ended); "random",
    uniform over the moves and stop with probability p_stop; "forward". Each is cheap, so all are
    computed and one is picked."""
    B = steps.shape[0]
    expert = plan_action(episodes.expert_actions, steps)
    k1, k2 = jax.random.split(key)
    moves = jax.random.randint(k2, (B,), FORWARD, TURN_RIGHT + 1)  # forward, turn left or right
    random = jnp.where(jax.random.uniform(k1, (B,)) < p_stop, STOP, moves)
    forward = jnp.full((B,), FORWARD, jnp.int32)
    return jnp.stack([expert, random.astype(jnp.int32), forward])[which]


def recent_frames(features, t, b, num_frames: int):
    """The answerer's frame buffer after step t of episode b: features (T, B, F) of steps
    t - num_frames + 1 .. t, oldest first, with their mask (False before step 0): what the agent's
    carry holds then (`Agent.act` pushes each step's features). t, b (N,) int -> (N, K, F), (N, K)."""
    steps = t[:, None] - (num_frames - 1) + jnp.arange(num_frames)
    return features[jnp.clip(steps, 0), b[:, None]], steps >= 0


def rollout_planned_rewards(agent: Agent, params: dict, features, imagined, where, tokens, token_mask, answer,
                    rewards: RewardConfig = RewardConfig()) -> jax.Array:
    """r_m (T, B) of a rollout, computed after it, only at the steps `where` (T, B) holds (the
    planner's steps of running episodes; 0 elsewhere): the mental image of that step's imagined
    code (VAE decode + perception CNN) with the last 4 frames, against the last 5 frames.
    features (T, B, F) and imagined (T, B, D): the rollout's; tokens, token_mask (B, L), answer (B,).

    The steps are gathered into chunks of B and a loop runs over as many chunks as they fill, so
    the decode and the encode run once per planner step, batched, rather than for every env at
    every step inside the rollout's scan. The same values as computing it at every step and
    masking (a test)."""
    T, B = where.shape
    N, K = T * B, agent.config.qa.num_frames
    count = jnp.where(rewards.use_planned, jnp.sum(where), 0)  # switched off: no chunk runs
    (idx,) = jnp.nonzero(where.reshape(-1), size=N + B, fill_value=0)  # padded by one chunk

    def chunk(i, r):
        sel = jax.lax.dynamic_slice(idx, (i * B,), (B,))
        t, b = sel // B, sel % B
        frames, fmask = recent_frames(features, t, b, K)
        tok, tmask = tokens[b], token_mask[b]
        logits = agent.qa.answer(params["qa"], frames, fmask, tok, tmask)
        with_m = agent.answer_with_mental_image(params, frames, fmask, imagined[t, b], tok, tmask)
        live = i * B + jnp.arange(B) < count
        return r.at[jnp.where(live, sel, N)].set(planned_reward(with_m, logits, answer[b], rewards),
                                                 mode="drop")

    r = jax.lax.fori_loop(0, (count + B - 1) // B, chunk, jnp.zeros((N,), jnp.float32))
    return r.reshape(T, B)


def episode_summary(traj: Trajectory, valid) -> dict:
    """Batch means of what an RL stage logs: rewards per episode, answer accuracy, length, stop
    rate, d_T and d_delta (over `valid` episodes)."""
    mean = lambda x: masked_mean(x, valid)  # noqa: E731
    idx = traj.n_actions
    d_T = jnp.take_along_axis(traj.dist, idx[None], 0)[0]
    return {"return": mean(jnp.sum(traj.rewards, 0)), "r_f": mean(jnp.sum(traj.r_f, 0)),
            "r_p": mean(jnp.sum(traj.r_p, 0)), "r_m": mean(jnp.sum(traj.r_m, 0)),
            "answer_accuracy": mean(traj.correct.astype(jnp.float32)), "episode_length": mean(idx.astype(jnp.float32)),
            "stop_rate": mean(traj.stopped.astype(jnp.float32)), "d_T": mean(d_T), "d_delta": mean(traj.dist[0] - d_T)}

