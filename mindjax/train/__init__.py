"""Training: advantages, rewards, train state, checkpoints and run folders (the stages build on these).

    advantage   gae (reverse lax.scan), td_errors, discounted_returns, MovingAverageBaseline
    rewards     RewardConfig; final_reward r_f, progressive_reward r_p, planned_reward r_m, total_reward
    checkpoint  TrainState, Checkpoints (orbax CheckpointManager), check_finite, params_sha256
    runs        RunDir: config.json, metrics.jsonl, checkpoints/, summary.json; resume, never overwrite
"""

from mindjax.train.advantage import (
    GAE_LAMBDA, GAMMA, Advantages, MovingAverageBaseline, discounted_returns, gae, td_errors,
)
from mindjax.train.checkpoint import (
    CheckpointConfigError, Checkpoints, NonFiniteLossError, TrainState, check_finite, config_differences,
    config_to_dict, params_sha256,
)
from mindjax.train.rewards import (
    RewardConfig, answer_probability, final_reward, planned_reward, progressive_reward, total_reward,
)
from mindjax.train.runs import RunDir

__all__ = [
    "GAMMA", "GAE_LAMBDA", "Advantages", "gae", "td_errors", "discounted_returns", "MovingAverageBaseline",
    "RewardConfig", "final_reward", "progressive_reward", "planned_reward", "answer_probability", "total_reward",
    "TrainState", "Checkpoints", "CheckpointConfigError", "NonFiniteLossError", "check_finite",
    "params_sha256", "config_to_dict", "config_differences",
    "RunDir",
]
