"""Stage `reinforce`: EmbodiedQA's fine-tuning of PACMAN (the BC+REINFORCE row of Table 1).

The same rollouts as a2c (`mindjax.train.rl`), but no critic: the return G_t (discounted, of the
shaped distance reward r_p and the terminal answer reward r_f by default) minus a moving-average
baseline b weighs log pi(a_t); b follows the mean return of the steps taken."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mindjax import checks
from mindjax.train import rl
from mindjax.train.advantage import MovingAverageBaseline, discounted_returns
from mindjax.train.rewards import RewardConfig
from mindjax.train.stage import Stage, masked_mean


@dataclasses.dataclass(frozen=True)
class ReinforceStageConfig(rl.RLStageConfig):
    baseline_decay: float = 0.9
    # EmbodiedQA's shaped reward: the progressive distance reward plus the terminal answer reward
    rewards: RewardConfig = RewardConfig(use_planned=False)

    def __post_init__(self):
        super().__post_init__()
        if not 0 <= self.baseline_decay < 1:
            checks.bad(self, "baseline_decay", "must lie in [0, 1)")


class Extra(NamedTuple):
    baseline: jax.Array  # () the moving average of the return
    baseline_count: jax.Array  # () updates it has averaged


def init_extra(ctx, params):
    return Extra(baseline=jnp.float32(0.0), baseline_count=jnp.int32(0))


def _baseline(ctx, extra):
    return MovingAverageBaseline(extra.baseline, extra.baseline_count, float(ctx.config.baseline_decay))


def loss(ctx, params, extra, data, key):
    cfg, traj = ctx.config, data.traj
    logp, ent, _, mask = rl.log_probs(ctx, params, data)
    returns = discounted_returns(traj.rewards, traj.done, gamma=cfg.gamma)
    a = _baseline(ctx, extra).advantages(returns)
    policy_loss = -masked_mean(a * logp, mask)
    entropy = masked_mean(ent, mask)
    total = policy_loss - cfg.entropy_coef * entropy
    metrics = {"advantage": masked_mean(a, mask), "mean_return_step": masked_mean(returns, mask),
               "step_count": jnp.sum(mask.astype(jnp.float32)), **rl.summary(data)}
    return total, {"policy_loss": policy_loss, "entropy": entropy}, metrics


def after_update(ctx, extra, metrics, step):
    # the baseline follows the mean return over the steps just taken
    b = _baseline(ctx, extra).update(metrics["mean_return_step"])
    return Extra(baseline=b.value, baseline_count=b.count), {"baseline": b.value}


STAGE = Stage(name="reinforce", config=ReinforceStageConfig, trains=("navigator", "question"),
              needs=("perception", "vae", "imagery", "qa"), prepare=rl.prepare, loss=loss, Data=rl.Data, Extra=Extra,
              key_metric="return", init_from="bc", init_extra=init_extra,
              after_update=after_update, frames=lambda ctx: ctx.config.batch_size * ctx.config.max_actions,
              prepare_config=rl.rollout_config, rolls_out=True)
