"""Stage `dagger`: imitation on the navigator's own rollouts (DAgger, Ross et al. 2011), after bc.

Behaviour cloning sees only the expert's states; once a cloned navigator leaves them (walks past
the target, turns too far) it meets states it was never shown, and its errors compound. Per
update this stage rolls the current navigator out with its sampling policy (as the RL stages do,
`mindjax.train.rl`: spawns among `spawn_levels`, episodes of up to `max_actions`), labels every
state it reached with the action a minimum-action walker would take there
(`mindjax.sim.expert.corrective_action`: walk along the geodesic distance field to the target's
position, turn to the viewpoint's heading, stop), and trains the planner and controller on those
labels along the rollout's own decisions (`Agent.replay` with the rollout's planner steps):

- the planner, where it chose (the rollout's planner steps) and where the labelled walker would
  have given control back to it (the label differs from the action being carried out): cross-
  entropy with the label;
- the controller, where it was asked: continue = the label repeats the action being carried out.

DAgger trains on the union of the expert's demonstrations and the learner's relabelled states;
here each update adds bc's own loss on a batch of expert segments (`mindjax.train.bc`, at its
last curriculum level: every spawn 1 .. `window` actions before the arrival), weighted `bc_weight`;
it includes the navigator's auxiliary heads' losses when it has some (`aux_weight`, logged as
`bc_aux_*`).
Without it the rollouts' labels, which rarely say stop (a learner seldom reaches the target),
unlearn the stop: the greedy navigator then never stops (docs/log.md). The relabelled states are the
current policy's rollouts only, not aggregated over iterations (the navigator starts from bc's
parameters and moves slowly)."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mindjax import checks
from mindjax.actions import STOP
from mindjax.train import bc, rl
from mindjax.train.episodes import Trajectory, episode_summary
from mindjax.train.rewards import RewardConfig
from mindjax.train.stage import Stage, cross_entropy, masked_mean, previous_actions


@dataclasses.dataclass(frozen=True)
class DAggerStageConfig(rl.RLStageConfig, bc.SegmentConfig):
    lr: float = 3e-4  # the small preset's best rate for 200 updates from bc's 800 (docs/log.md)
    # nothing to pay: the rollout's rewards are not read (r_m's mental images are not computed)
    rewards: RewardConfig = RewardConfig(use_final=False, use_progressive=False, use_planned=False)
    bc_weight: float = 1.0  # weight of bc's loss on the expert's segments (bc.SegmentConfig's; 0: rollouts only)

    def __post_init__(self):
        super().__post_init__()
        checks.number(self, "bc_weight", allow_zero=True)


class Data(NamedTuple):
    demo: bc.Data  # expert segments
    traj: Trajectory  # (T, B, ...) the episodes rolled out, with the corrective walker's labels
    valid: jax.Array  # (B,)
    tokens: jax.Array
    token_mask: jax.Array


def prepare(ctx, params, extra, batch, key):
    k_demo, k_run = jax.random.split(key)
    last = bc.Extra.at(ctx.path_length)
    demo = bc.prepare(ctx, params, last, batch, k_demo)
    d = rl.prepare(ctx, params, extra, batch, k_run, corrective=True)
    return Data(demo=demo, traj=d.traj, valid=d.valid, tokens=d.tokens, token_mask=d.token_mask)


def loss(ctx, params, extra, data, key):
    agent, traj = ctx.agent, data.traj
    y = traj.labels
    q = agent.encode_question(params, data.tokens, data.token_mask)
    rep = agent.replay(params["navigator"], q, traj.features, traj.minds, traj.actions, traj.planned)
    mask = traj.active & data.valid[None]
    carried = previous_actions(traj.actions)
    asked = ~rep.forced & mask
    to_planner = (rep.planned | (asked & (y != carried))) & mask
    planner_ce = masked_mean(cross_entropy(rep.planner_logits, y), to_planner)
    controller_ce = masked_mean(cross_entropy(rep.controller_logits, (y == carried).astype(jnp.int32)), asked)
    taken_agrees = masked_mean((traj.actions == y).astype(jnp.float32), mask)
    demo_loss, demo_terms, demo_metrics = bc.loss(ctx, params, None, data.demo, None)
    demo_aux = {f"bc_{k}": v for k, v in {**demo_terms, **demo_metrics}.items() if k.startswith("aux_")}
    terms = {"planner_ce": planner_ce, "controller_ce": controller_ce, "bc_loss": demo_loss}
    metrics = {"label_agreement": taken_agrees,
               "label_stop": masked_mean((y == STOP).astype(jnp.float32), mask),
               "bc_action_accuracy": demo_metrics["action_accuracy"],
               **episode_summary(traj, data.valid), **demo_aux}
    return planner_ce + controller_ce + ctx.config.bc_weight * demo_loss, terms, metrics


STAGE = Stage(name="dagger", config=DAggerStageConfig, trains=("navigator", "question"),
              needs=("perception", "vae", "imagery", "qa"), prepare=prepare, loss=loss, Data=Data,
              key_metric="label_agreement", init_from="bc",
              frames=lambda ctx: ctx.config.batch_size * (ctx.config.max_actions + ctx.config.window),
              cache_poses=bc.STAGE.cache_poses, frozen_frames=bc.frozen_frames, cache_reads=bc.STAGE.cache_reads, rolls_out=True)
