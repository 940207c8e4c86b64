"""Stage `a2c`: synchronous advantage actor-critic fine-tuning (the paper's A3C, with a batch of
envs stepped in lockstep in place of asynchronous workers).

Per update: B full episodes with the sampling policy (`mindjax.train.rl`), rewards
R = r_p + r_m (+ r_f at the last step) each switchable for the ablation, GAE (gamma 0.99,
lambda 1.0) over primitive steps with the critic's value of the planner state, then

    loss = -mean(A_t * log pi(a_t)) + value_coef * mean(0.5 (G_t - V(s_t))^2) - entropy_coef * mean(H_t)

over the steps taken (log pi sums the planner's choice at planner steps and the controller's
decision where it was asked)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from mindjax import checks
from mindjax.train import rl
from mindjax.train.advantage import gae
from mindjax.train.stage import Stage, masked_mean


@dataclasses.dataclass(frozen=True)
class A2CStageConfig(rl.RLStageConfig):
    gae_lambda: float = 1.0  # the paper's
    value_coef: float = 0.5

    def __post_init__(self):
        super().__post_init__()
        if not 0 <= self.gae_lambda <= 1:
            checks.bad(self, "gae_lambda", "must lie in [0, 1]")
        checks.number(self, "value_coef", allow_zero=True)


def loss(ctx, params, extra, data, key):
    cfg, traj = ctx.config, data.traj
    logp, ent, values, mask = rl.log_probs(ctx, params, data)
    v = jax.lax.stop_gradient(values)
    adv = gae(traj.rewards, v, jnp.zeros_like(v[0]), traj.done, gamma=cfg.gamma, lam=cfg.gae_lambda,
              next_values=jnp.concatenate([v[1:], jnp.zeros_like(v[:1])], 0))
    a = jax.lax.stop_gradient(adv.advantages)
    policy_loss = -masked_mean(a * logp, mask)
    value_loss = masked_mean(0.5 * (jax.lax.stop_gradient(adv.returns) - values) ** 2, mask)
    entropy = masked_mean(ent, mask)
    total = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy
    terms = {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy}
    metrics = {"advantage": masked_mean(a, mask), "advantage_abs": masked_mean(jnp.abs(a), mask),
               "value": masked_mean(v, mask), **rl.summary(data)}
    return total, terms, metrics


STAGE = Stage(name="a2c", config=A2CStageConfig, trains=("navigator", "question"),
              needs=("perception", "vae", "imagery", "qa"), prepare=rl.prepare, loss=loss, Data=rl.Data,
              key_metric="return", init_from="bc",
              frames=lambda ctx: ctx.config.batch_size * ctx.config.max_actions,
              prepare_config=rl.rollout_config, rolls_out=True)
