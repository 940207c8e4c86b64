"""A gymnax-style view of the EQA environment, for the JAX RL ecosystem's trainers (PureJaxRL's
PPO and the like), which step environments as `(obs, state, reward, done, info)`:

    env = GymnaxEQA(EQAEnv(EnvConfig(max_actions=50)), observation="rgbd")
    params = env.make_params(scene, pool)            # a house and its episode pool (random_episodes)
    obs, state = env.reset(key, params)
    obs, state, reward, done, info = env.step(key, state, action, params)   # auto-resets

Observation and key in, as gymnax has it: the policy reads `obs` (not the whole `State`); `reset`
draws the first episode of the pool with `key`, and `step` draws the next one with its `key`
whenever an episode ends (AutoResetWrapper: the returned reward, done and info are the finished
step's, obs already the next episode's first frame). Everything jits and vmaps over houses: stack
the params of several houses (`mindjax.sim.stack`) and vmap `reset` / `step`.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from mindjax.scenes.arrays import SceneArrays
from mindjax.sim.env import AutoResetWrapper, EQAEnv, Episode, State

OBSERVATIONS = ("rgb", "depth", "rgbd")
# the step's bookkeeping handed back as `info` (not the pool or the key it carries)
INFO_KEYS = ("dist_to_target", "d_0", "steps", "terminated", "truncated", "invalid_action", "r_p")


@flax.struct.dataclass
class EnvParams:
    """What a gymnax environment's params hold here: the house and its pool of episodes (leading
    axis E, each with its distance field)."""

    scene: SceneArrays
    pool: Episode


class GymnaxEQA:
    """The EQA env as a gymnax environment; `observation` is "rgb" (H, W, 3), "depth" (H, W) in
    metres, or "rgbd" (H, W, 4) with depth divided by `depth_scale` and clipped to [0, 1]."""

    def __init__(self, env: EQAEnv, observation: str = "rgb", depth_scale: float = 10.0):
        if observation not in OBSERVATIONS:
            raise ValueError(f"GymnaxEQA.observation: must be one of {list(OBSERVATIONS)} (got {observation!r})")
        self.env, self.auto, self.observation, self.depth_scale = env, AutoResetWrapper(env), observation, depth_scale

    @property
    def num_actions(self) -> int:
        return self.env.num_actions

    @property
    def observation_shape(self) -> tuple[int, ...]:
        c = self.env.config.camera
        return {"rgb": (c.height, c.width, 3), "depth": (c.height, c.width), "rgbd": (c.height, c.width, 4)}[
            self.observation]

    def make_params(self, scene: SceneArrays, pool: Episode) -> EnvParams:
        if pool.distance is None or jnp.ndim(pool.start_pose) != 2:
            raise ValueError("GymnaxEQA.make_params: the pool needs a leading episode axis and distance fields "
                             "(random_episodes(rng, house, scene, n) or a vmapped make_episode)")
        return EnvParams(scene=scene, pool=pool)

    def _obs(self, state: State) -> jax.Array:
        if self.observation == "rgb":
            return state.obs.rgb
        if self.observation == "depth":
            return state.obs.depth
        d = jnp.clip(state.obs.depth / self.depth_scale, 0.0, 1.0)[..., None]
        return jnp.concatenate([state.obs.rgb, d], axis=-1)

    def reset(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, State]:
        state = self.auto.reset(key, params.scene, params.pool)
        return self._obs(state), state

    def step(self, key: jax.Array, state: State, action, params: EnvParams):
        """(obs, state, reward, done, info) of one action; an ended episode is replaced by one drawn
        from `params.pool` with `key`. `params` is the one `reset` took (its pool is in the state)."""
        del params  # the pool travels in the state (AutoResetWrapper), the same arrays
        state = state.replace(info=dict(state.info, key=key))
        new = self.auto.step(state, action)
        info = {k: new.info[k] for k in INFO_KEYS}
        return self._obs(new), new, new.reward, new.done, info


__all__ = ["GymnaxEQA", "EnvParams", "OBSERVATIONS", "INFO_KEYS"]
