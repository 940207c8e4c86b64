"""What the stages that roll the navigator out share (a2c and reinforce; dagger takes the config
and the rollout): a batch of full episodes per update, rolled out with the current (sampling)
policy (`prepare`; for dagger labelled by the corrective walker), and, for a2c and reinforce, the
log-probabilities and entropies of the actions taken, recomputed with gradients by `Agent.replay`.

These stages train the navigator and its question encoder; the perception CNN, the MIND module
(VAE + imagery model) and the answerer stay frozen, as in the paper. They start from the `bc`
stage's parameters."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mindjax import checks
from mindjax.data.spawns import SPAWN_LEVELS
from mindjax.sim.env import EnvConfig, EQAEnv
from mindjax.train.episodes import Trajectory, episode_summary, run_episodes, sample_levels, spawn_episodes
from mindjax.train.rewards import SWITCHES, RewardConfig
from mindjax.train.stage import StageConfig


@dataclasses.dataclass(frozen=True)
class RLStageConfig(StageConfig):
    """Shared by a2c and reinforce: full episodes of up to `max_actions` actions per update."""

    lr: float = 1e-4  # the paper's (A3C fine-tuning)
    max_actions: int = 50  # N of the rollout; an episode still running then is truncated
    spawn_levels: tuple[str, ...] = ("T-10", "T-30", "T-50")  # episodes start from these spawns
    gamma: float = 0.99
    entropy_coef: float = 0.001
    rewards: RewardConfig = RewardConfig()

    def __post_init__(self):
        super().__post_init__()
        checks.positive_int(self, "max_actions")
        checks.number(self, "entropy_coef", allow_zero=True)
        if not 0 <= self.gamma <= 1:
            checks.bad(self, "gamma", "must lie in [0, 1]")
        if (not isinstance(self.spawn_levels, tuple) or not self.spawn_levels
                or any(s not in SPAWN_LEVELS for s in self.spawn_levels)):
            checks.bad(self, "spawn_levels", f"must be a non-empty tuple of {list(SPAWN_LEVELS)}")
        if not isinstance(self.rewards, RewardConfig):
            checks.bad(self, "rewards", "must be a RewardConfig")

    # the reward switches are inputs of the update's program: the ablation's variants compile one
    # update, and a2c's rollout is reinforce's despite their different default rewards (rollout_config)
    def program_inputs(self) -> dict:
        return {"rewards": self.rewards.switches()}

    def with_program_inputs(self, values: dict) -> "RLStageConfig":
        return dataclasses.replace(self, rewards=self.rewards.with_switches(values["rewards"]))

    def program_key(self) -> "RLStageConfig":
        return dataclasses.replace(self, rewards=dataclasses.replace(self.rewards, **{f: True for f in SWITCHES}))


def rollout_config(cfg: RLStageConfig) -> RLStageConfig:
    """The RL fields of `cfg` (those `prepare` reads among them), the rest at their defaults: a2c
    and reinforce configs that agree there share one compiled rollout (`Stage.prepare_config`)."""
    own = set(f.name for f in dataclasses.fields(RLStageConfig)) - set(f.name for f in dataclasses.fields(StageConfig))
    return RLStageConfig(**{f: getattr(cfg, f) for f in sorted(own)})


class Data(NamedTuple):
    traj: Trajectory  # (T, B, ...) the episodes rolled out
    valid: jax.Array  # (B,) not padding
    tokens: jax.Array  # (B, Lq)
    token_mask: jax.Array  # (B, Lq)


def env_for(ctx) -> EQAEnv:
    return EQAEnv(EnvConfig(camera=ctx.camera, max_actions=ctx.config.max_actions))


def prepare(ctx, params, extra, batch, key, corrective: bool = False):
    """Roll out the batch's episodes (no gradient) from spawns drawn among `spawn_levels` (with
    `corrective`, labelled by the corrective walker: `run_episodes`)."""
    b = batch.questions
    k_level, k_run = jax.random.split(key)
    levels = sample_levels(k_level, b, tuple(SPAWN_LEVELS.index(s) for s in ctx.config.spawn_levels))
    eps = spawn_episodes(b, levels)
    traj = run_episodes(ctx.agent, env_for(ctx), params, k_run, eps, rewards=ctx.config.rewards, corrective=corrective)
    return Data(traj=traj, valid=eps.valid, tokens=b.tokens, token_mask=b.token_mask)


def log_probs(ctx, params, data):
    """(log pi(a_t) summed over the planner and controller decisions taken, entropy, values,
    step mask) along the rollout, with gradients."""
    agent, traj = ctx.agent, data.traj
    q = agent.encode_question(params, data.tokens, data.token_mask)
    rep = agent.replay(params["navigator"], q, traj.features, traj.minds, traj.actions, traj.planned)
    mask = traj.active & data.valid[None]
    logp = rep.planner_log_prob + rep.controller_log_prob  # each 0 where its decision was not taken
    plp = jax.nn.log_softmax(rep.planner_logits, -1)
    clp = jax.nn.log_softmax(rep.controller_logits, -1)
    ent = (jnp.where(rep.planned, -jnp.sum(jnp.exp(plp) * plp, -1), 0.0)
           + jnp.where(rep.forced, 0.0, -jnp.sum(jnp.exp(clp) * clp, -1)))
    return logp, ent, rep.value, mask


def summary(data):
    return episode_summary(data.traj, data.valid)
