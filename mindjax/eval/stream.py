"""Evaluation as a stream: many episodes through a few slots, each slot starting the next episode
as soon as its own has ended.

    out = stream_episodes(agent, env, params, key, episodes, which, slots=64)   # jitted
    out["metrics"]["success"], out["logits"]                                      # (N,), (N, A)

A lockstep batch (`mindjax.train.episodes.run_episodes`) steps every episode until the longest has
ended, so a batch with one navigator that never stops costs the action limit in every slot. Here
S slots run N episodes (N >> S): when a slot's episode ends (its stop or its last action), its
metrics are written out and the slot takes the next episode of the queue, so every step renders
and acts for running episodes only, until the queue runs dry. The per-episode results are the
lockstep's (a test compares them): the same `Agent.act`, `EQAEnv.transition` and camera, the
answer from the frames the agent held when it ended, running sums instead of trajectories.

A new episode in a slot starts from `EQAEnv.begin` (its house, spawn and target; no frame
rendered), and every slot's frame is rendered once at the end of the step, at the pose it now holds:
one render per slot and step, as in the lockstep. Invalid episodes (a spawn missing at that level)
are never started; their entries hold zeros.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from mindjax.eval.metrics import in_room, summary_metrics
from mindjax.sim.env import Episode, EQAEnv
from mindjax.train.agent import Agent
from mindjax.train.episodes import EpisodeSpecs, scripted_actions


def _where(mask, new, old):
    """Per slot: `new` where mask (S,) holds, else `old` (pytrees of leading axis S)."""
    return jax.tree_util.tree_map(lambda a, b: jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b),
                                  new, old)


@functools.partial(jax.jit, static_argnames=("agent", "env", "slots", "success_radius"))
def stream_episodes(agent: Agent, env: EQAEnv, params, key, episodes: EpisodeSpecs, which, slots: int,
                    success_radius: float) -> dict:
    """{"metrics": {name: (N,)} (`mindjax.eval.metrics.summary_metrics`), "logits": (N, A)} of the N
    `episodes` run greedily through `slots` slots. `which`: None for the agent's own navigator, else
    the index of a scripted driver in `mindjax.train.episodes.SCRIPTED` (traced: one program for all)."""
    N = episodes.start_pose.shape[0]
    S, T = slots, env.config.max_actions
    A = agent.config.qa.num_answers
    queue = jnp.argsort(~episodes.valid, stable=True).astype(jnp.int32)  # the valid episodes first, in order
    n_valid = jnp.sum(episodes.valid).astype(jnp.int32)
    q_all = agent.encode_question(params, episodes.tokens, episodes.token_mask)

    def take(idx):  # the episodes at idx (S,), clipped (an idle slot holds a copy it never reports)
        return jax.tree_util.tree_map(lambda x: x[jnp.clip(idx, 0, N - 1)], episodes)

    def begin(idx, obs):
        ep = take(idx)
        st = jax.vmap(env.begin)(ep.scene, Episode(ep.start_pose, ep.target_xy, ep.distance), obs)
        room = jax.vmap(in_room)(ep.scene.room_rect, ep.room, st.pose[:, :2])
        sums = {"d_min": st.info["dist_to_target"], "path": jnp.zeros(S, jnp.float32), "r_e": room,
                "prev_xy": st.pose[:, :2]}
        return st, sums

    def render(st):
        return st.replace(obs=jax.vmap(env.observe)(st.scene, st.pose))

    first = jnp.where(jnp.arange(S) < n_valid, queue[jnp.clip(jnp.arange(S), 0, N - 1)], N)
    st0, sums0 = begin(first, None)
    st0 = render(st0)
    blank = {"d_0": jnp.zeros(N, jnp.float32), "d_T": jnp.zeros(N, jnp.float32), "d_min": jnp.zeros(N, jnp.float32),
             "n_actions": jnp.zeros(N, jnp.int32), "stopped": jnp.zeros(N, bool), "r_T": jnp.zeros(N, bool),
             "r_e": jnp.zeros(N, bool), "path_length": jnp.zeros(N, jnp.float32), "logits": jnp.zeros((N, A))}
    carry0 = (jnp.int32(0), key, st0, agent.initial_carry((S,)), first, jnp.minimum(n_valid, S), sums0, blank)

    def running(c):
        return jnp.any(c[4] < N)

    def step(c):
        t, key, st, ac, slot, nxt, sums, out = c
        key, k_act, k_drv = jax.random.split(key, 3)
        live = slot < N
        ep = take(slot)
        action = None if which is None else scripted_actions(which, ep, st.info["steps"], k_drv)
        ac, act = agent.act(params, k_act, ac, agent.view(st.obs), q_all[jnp.clip(slot, 0, N - 1)], greedy=True,
                            action=action)
        moved = jax.vmap(env.transition)(st, act.action)
        xy = moved.pose[:, :2]
        dist = moved.info["dist_to_target"]
        room = jax.vmap(in_room)(ep.scene.room_rect, ep.room, xy)
        sums = {"d_min": jnp.minimum(sums["d_min"], dist),
                "path": sums["path"] + jnp.linalg.norm(xy - sums["prev_xy"], axis=-1),
                "r_e": sums["r_e"] | room, "prev_xy": xy}
        ended = moved.done & live
        at = jnp.where(ended, slot, N)  # out of range: dropped
        logits = agent.answer(params, ac, ep.tokens, ep.token_mask)
        put = lambda buf, v: buf.at[at].set(v.astype(buf.dtype), mode="drop")  # noqa: E731
        out = {"d_0": put(out["d_0"], moved.info["d_0"]), "d_T": put(out["d_T"], dist),
               "d_min": put(out["d_min"], sums["d_min"]), "n_actions": put(out["n_actions"], moved.info["steps"]),
               "stopped": put(out["stopped"], moved.info["terminated"]), "r_T": put(out["r_T"], room),
               "r_e": put(out["r_e"], sums["r_e"]), "path_length": put(out["path_length"], sums["path"]),
               "logits": put(out["logits"], logits)}
        # the slots whose episode ended take the next ones of the queue, in slot order
        k = nxt + jnp.cumsum(ended) - 1
        new_slot = jnp.where(k < n_valid, queue[jnp.clip(k, 0, N - 1)], N)
        fresh, fresh_sums = begin(new_slot, moved.obs)
        st = _where(ended, fresh, moved)
        sums = _where(ended, fresh_sums, sums)
        ac = _where(ended, agent.initial_carry((S,)), ac)
        slot = jnp.where(ended, new_slot, slot)
        return t + 1, key, render(st), ac, slot, nxt + jnp.sum(ended), sums, out

    # every episode ends within T actions, and a slot runs at most ceil(N / S) + 1 of them
    limit = (T + 1) * (-(-N // S) + 1)
    _, _, _, _, _, _, _, out = jax.lax.while_loop(lambda c: running(c) & (c[0] < limit), step, carry0)
    m = summary_metrics(out["d_0"], out["d_T"], out["d_min"], out["n_actions"], out["stopped"], out["r_T"],
                        out["r_e"], out["path_length"], out["logits"], episodes.answer, success_radius)
    return {"metrics": m, "logits": out["logits"], "valid": episodes.valid}
