"""What the a2c and reinforce stages share: a batch of full episodes per update, rolled out with
the current (sampling) policy, and the log-probabilities and entropies of the actions taken,
recomputed with gradients by `Agent.replay`.

Both stages train the navigator and its question encoder; the perception CNN, the MIND module
(VAE + imagery model) and the answerer stay frozen, as in the paper. They start from the `bc`
stage's parameters."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mindjax.data.expert import SPAWN_LEVELS
from mindjax.sim.env import EnvConfig, EQAEnv
from mindjax.train.episodes import episode_summary, run_episodes, sample_levels, spawn_episodes


def env_for(ctx) -> EQAEnv:
    return EQAEnv(EnvConfig(camera=ctx.camera, max_actions=ctx.config.max_actions))


def prepare(ctx, params, batch, key, extra):
    """Roll out the batch's episodes (no gradient) from spawns drawn among `spawn_levels`."""
    b = batch["batch"]
    k_level, k_run = jax.random.split(key)
    levels = sample_levels(k_level, b, tuple(SPAWN_LEVELS.index(s) for s in ctx.config.spawn_levels))
    eps = spawn_episodes(b, levels)
    traj = run_episodes(ctx.agent, env_for(ctx), params, k_run, eps, rewards=ctx.config.rewards)
    return {"traj": traj, "valid": eps.valid, "tokens": b.tokens, "token_mask": b.token_mask}


def log_probs(ctx, params, data):
    """(log pi(a_t) summed over the planner and controller decisions taken, entropy, values,
    step mask) along the rollout, with gradients."""
    agent, traj = ctx.agent, data["traj"]
    q = agent.encode_question(params, data["tokens"], data["token_mask"])
    rep = agent.replay(params["navigator"], q, traj.features, traj.minds, traj.actions, traj.planned)
    mask = traj.active & data["valid"][None]
    logp = rep.planner_log_prob + rep.controller_log_prob  # each 0 where its decision was not taken
    plp = jax.nn.log_softmax(rep.planner_logits, -1)
    clp = jax.nn.log_softmax(rep.controller_logits, -1)
    ent = (jnp.where(rep.planned, -jnp.sum(jnp.exp(plp) * plp, -1), 0.0)
           + jnp.where(rep.forced, 0.0, -jnp.sum(jnp.exp(clp) * clp, -1)))
    return logp, ent, rep.value, mask


def summary(data):
    return episode_summary(data["traj"], data["valid"])
