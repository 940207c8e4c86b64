"""Training: the agent, the eight stages, and what they share.

    agent       AgentConfig / Agent: the models wired together (variants pacman, mind, blindfold)
    stage       Stage (what a stage declares), StageConfig, StageBatch, make_update:
                prepare (no grad) -> loss (grad) -> clip + Adam, jitted by the caller
    perception, vae, imagery, qa, bc, a2c, reinforce, dagger   one module per stage: its config
                class, its Data / Extra, prepare, loss, and STAGE
    registry    the stages in pipeline order (MODULES) and what is derived: STAGES, STAGE_CONFIGS,
                PRODUCERS, NAV_STAGES, PRETRAIN_STAGES
    config      TrainConfig (one section per registered stage); load_config(variant, size, overrides)
    episodes    run_episodes: the agent in a batch of houses, one lax.scan (a2c, reinforce, dagger, episode pictures)
    loop        build_stage (state, frozen models, jitted update, batches) and train_stage (the generic
                loop: NaN guard on every loss term, validation, checkpoints, summary); run_stage = both
    parallel    DataParallel (jax.sharding mesh over the batch axis), initialize_distributed

    advantage   gae (reverse lax.scan), discounted_returns, MovingAverageBaseline
    rewards     RewardConfig; final_reward r_f, progressive_reward r_p, planned_reward r_m (Trajectory.rewards sums them)
    checkpoint  TrainState, Checkpoints (orbax CheckpointManager), check_finite, params_sha256
    runs        fresh_run_dir (every run's own folder); RunDir: config.json, metrics.jsonl, checkpoints/,
                summary.json; resume, never overwrite
"""

from mindjax.train.advantage import (
    GAE_LAMBDA, GAMMA, Advantages, MovingAverageBaseline, discounted_returns, gae,
)
from mindjax.train.checkpoint import (
    CheckpointConfigError, Checkpoints, NonFiniteLossError, TrainState, check_finite, config_differences,
    config_to_dict, params_sha256,
)
from mindjax.train.rewards import (
    RewardConfig, answer_probability, final_reward, planned_reward, progressive_reward,
)
from mindjax.train.runs import RunDir
from mindjax.train.agent import Agent, AgentConfig, VARIANTS
from mindjax.train.config import STAGES, TrainConfig, load_config, read_config_file
from mindjax.train.episodes import EpisodeSpecs, Trajectory, run_episodes, spawn_episodes
from mindjax.train.loop import BuiltStage, build_stage, run_stage, train_stage
from mindjax.train.restore import StageOrderError
from mindjax.train.parallel import DataParallel, initialize_distributed

__all__ = [
    "GAMMA", "GAE_LAMBDA", "Advantages", "gae", "discounted_returns", "MovingAverageBaseline",
    "RewardConfig", "final_reward", "progressive_reward", "planned_reward", "answer_probability",
    "TrainState", "Checkpoints", "CheckpointConfigError", "NonFiniteLossError", "check_finite",
    "params_sha256", "config_to_dict", "config_differences",
    "RunDir", "Agent", "AgentConfig", "VARIANTS", "STAGES", "TrainConfig", "load_config", "read_config_file",
    "EpisodeSpecs", "Trajectory", "run_episodes", "spawn_episodes", "run_stage", "build_stage", "train_stage",
    "BuiltStage", "StageOrderError",
    "DataParallel", "initialize_distributed",
]
