"""Rollouts: `lax.scan` over `env.step` with a policy, no Python per step."""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from mindjax.sim.env import EQAEnv, State
from mindjax.sim.expert import Plan, clearance_field, plan_action, plan_path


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


def expert_plan(env: EQAEnv, state: State, target_yaw=None, max_actions: int | None = None) -> Plan:
    """The minimum-action expert's plan (`mindjax.sim.expert.plan_path`) from the state's pose to its
    target position (`state.target.target`), ending at heading `target_yaw`, or at any heading when it
    is None; `max_actions` (stop included) defaults to the env's."""
    L = env.config.max_actions if max_actions is None else int(max_actions)
    target = jnp.concatenate([state.target.target, jnp.zeros((1,)) if target_yaw is None
                              else jnp.asarray(target_yaw, jnp.float32).reshape(1)])
    return plan_path(state.scene, clearance_field(state.scene), state.pose, target, env.config.physics, L,
                     any_heading=target_yaw is None)


def expert_policy(plan: Plan):
    """A plan's actions as a policy for `rollout` (the action of step `info["steps"]`; stop after
    the plan's end, and at once when no path was found)."""

    def policy(state: State, key):
        del key
        return plan_action(plan.actions, state.info["steps"])

    return policy
