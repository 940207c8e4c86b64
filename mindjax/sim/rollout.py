"""Rollouts: `lax.scan` over `env.step` with a policy, no Python per step."""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from mindjax.sim.env import EQAEnv, State
from mindjax.sim.expert import expert_action


class Transition(NamedTuple):
    pose: jax.Array  # pose the action was taken from
    rgb: jax.Array  # frame seen at that pose
    action: jax.Array
    reward: jax.Array
    done: jax.Array  # the episode was over after this action
    dist_to_target: jax.Array  # after the action


def rollout(env: EQAEnv, policy: Callable[[State, jax.Array], jax.Array], state: State, key: jax.Array,
            n_steps: int) -> tuple[State, Transition]:
    """Run `policy(state, key) -> action` for `n_steps` steps (finished episodes stay put)."""

    def body(carry, _):
        st, k = carry
        k, sub = jax.random.split(k)
        a = policy(st, sub)
        nxt = env.step(st, a)
        tr = Transition(st.pose, st.obs.rgb, a, nxt.reward, nxt.done, nxt.info["dist_to_target"])
        return (nxt, k), tr

    (final, _), traj = jax.lax.scan(body, (state, key), None, length=n_steps)
    return final, traj


def expert_policy(env: EQAEnv):
    """The geodesic expert as a policy for `rollout`."""

    def policy(state: State, key):
        del key
        return expert_action(state.scene, state.target, state.pose, env.config.physics)

    return policy


def random_policy(p_stop: float = 0.0):
    """Uniform over forward / left / right, and stop with probability p_stop."""

    def policy(state: State, key):
        k1, k2 = jax.random.split(key)
        move = jax.random.randint(k1, (), 0, 3)
        return jnp.where(jax.random.uniform(k2) < p_stop, 3, move).astype(jnp.int32)

    return policy
