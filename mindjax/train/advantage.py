"""Advantages and returns over time-major rollouts: GAE, discounted returns, a REINFORCE baseline.

Arrays are time-major, shape (T, ...) with any batch shape after the time axis. Entry t
describes the transition (s_t, a_t, r_t, s_{t+1}):

    rewards[t]     r_t
    values[t]      V(s_t)
    terminated[t]  s_{t+1} is terminal (the agent stopped): its value is 0, nothing is bootstrapped
    truncated[t]   the episode was cut at t (step budget, end of the rollout window of an episode)
                   while s_{t+1} is not terminal: V(s_{t+1}) is bootstrapped, but the advantage chain
                   does not run on into the next episode
    last_value     V(s_T), the state after the rollout's last step (shape (...))
    next_values    optional (T, ...) V(s_{t+1}) of each transition's own successor. Needed where an
                   auto-resetting env replaces the truncated episode's final state by a reset state:
                   then values[t+1] is the value of the *new* episode and would be the wrong bootstrap.
                   By default next_values = concat(values[1:], last_value); when given,
                   next_values[-1] is V(s_T) and last_value is only checked for its shape.

GAE (Schulman et al. 2016), computed as a reverse `lax.scan`:

    delta_t = r_t + gamma * (1 - terminated_t) * V(s_{t+1}) - V(s_t)
    A_t     = delta_t + gamma * lambda * (1 - done_t) * A_{t+1},   done_t = terminated_t | truncated_t

and the value targets are A_t + V(s_t). lambda=1 gives bootstrapped Monte-Carlo returns minus the
values, lambda=0 the one-step TD errors. The paper's A2C setting is gamma=0.99, lambda=1.0.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import flax.struct
import jax
import jax.numpy as jnp
from jax import lax

GAMMA = 0.99  # the paper's A3C discount
GAE_LAMBDA = 1.0  # the paper's A3C lambda


def _check_coef(name: str, value) -> None:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and not 0.0 <= value <= 1.0:
        raise ValueError(f"{name}: must lie in [0, 1] (got {value!r})")


def _prepare(rewards, values, last_value, terminated, truncated, next_values, where):
    rewards = jnp.asarray(rewards)
    dtype = jnp.result_type(rewards.dtype, jnp.float32)
    rewards = rewards.astype(dtype)
    if rewards.ndim < 1:
        raise ValueError(f"{where}: rewards must be time-major with shape (T, ...) (got shape {rewards.shape})")
    shape = rewards.shape

    def same(name, x, default_false=False):
        if x is None and default_false:
            return jnp.zeros(shape, bool)
        x = jnp.asarray(x)
        if x.shape != shape:
            raise ValueError(f"{where}: {name} must have the shape of rewards {shape} (got {x.shape})")
        return x

    terminated = same("terminated", terminated).astype(bool)
    truncated = same("truncated", truncated, default_false=True).astype(bool)
    last_value = jnp.asarray(last_value, dtype)
    if last_value.shape != shape[1:]:
        raise ValueError(f"{where}: last_value must have shape {shape[1:]} (got {last_value.shape})")
    if values is not None:
        values = same("values", values).astype(dtype)
    if next_values is None:
        if values is None:
            # returns without a critic: only the final bootstrap is known
            next_values = jnp.zeros(shape, dtype).at[-1].set(last_value)
        else:
            next_values = jnp.concatenate([values[1:], last_value[None]], axis=0)
    else:
        next_values = same("next_values", next_values).astype(dtype)
    return rewards, values, terminated, truncated, next_values


class Advantages(NamedTuple):
    advantages: jax.Array  # (T, ...) A_t
    returns: jax.Array  # (T, ...) value targets A_t + V(s_t)


def gae(rewards, values, last_value, terminated, truncated=None, *, gamma=GAMMA, lam=GAE_LAMBDA,
        next_values: Optional[jax.Array] = None) -> Advantages:
    """Generalised advantage estimates and value targets, see the module docstring.

    rewards, values, terminated, truncated: (T, ...); last_value: (...). truncated=None: no
    truncations. gamma and lam may be Python floats (checked to lie in [0, 1]) or traced scalars."""
    _check_coef("gae: gamma", gamma)
    _check_coef("gae: lam", lam)
    rewards, values, terminated, truncated, next_values = _prepare(
        rewards, values, last_value, terminated, truncated, next_values, "gae")
    dtype = rewards.dtype
    not_term = 1.0 - terminated.astype(dtype)
    not_done = 1.0 - (terminated | truncated).astype(dtype)
    deltas = rewards + gamma * not_term * next_values - values

    def back(carry, x):
        delta, cont = x
        a = delta + gamma * lam * cont * carry
        return a, a

    _, adv = lax.scan(back, jnp.zeros(rewards.shape[1:], dtype), (deltas, not_done), reverse=True)
    return Advantages(adv, adv + values)


def discounted_returns(rewards, terminated, truncated=None, last_value=None, *, gamma=GAMMA,
                       next_values: Optional[jax.Array] = None) -> jax.Array:
    """Discounted returns G_t = r_t + gamma * (1 - terminated_t) * [done_t ? V(s_{t+1}) : G_{t+1}].

    The rollout's end bootstraps from last_value (or next_values[-1] when next_values is given);
    last_value=None (REINFORCE, no critic) bootstraps 0 there. A truncated step t bootstraps from
    next_values[t], or 0 without next_values (no critic: nothing to bootstrap from)."""
    _check_coef("discounted_returns: gamma", gamma)
    rewards = jnp.asarray(rewards)
    if last_value is None:
        last_value = jnp.zeros(rewards.shape[1:], jnp.result_type(rewards.dtype, jnp.float32))
    # no critic: the successor values are only the final bootstrap (or the ones given)
    rewards, _, terminated, truncated, next_values = _prepare(
        rewards, None, last_value, terminated, truncated, next_values, "discounted_returns")
    dtype = rewards.dtype
    not_term = 1.0 - terminated.astype(dtype)
    done = (terminated | truncated).astype(dtype)

    def back(carry, x):
        r, nt, d, nv = x
        g = r + gamma * nt * (d * nv + (1.0 - d) * carry)
        return g, g

    _, ret = lax.scan(back, next_values[-1], (rewards, not_term, done, next_values), reverse=True)
    return ret


@flax.struct.dataclass
class MovingAverageBaseline:
    """REINFORCE's moving-average baseline b: b <- decay * b + (1 - decay) * mean(returns).

    The first update sets b to the batch mean (no bias towards the initial 0)."""
    value: jax.Array  # () float32
    count: jax.Array  # () int32 number of updates so far
    decay: float = flax.struct.field(pytree_node=False, default=0.9)

    @classmethod
    def create(cls, decay: float = 0.9) -> "MovingAverageBaseline":
        if isinstance(decay, bool) or not isinstance(decay, (int, float)) or not 0.0 <= decay < 1.0:
            raise ValueError(f"MovingAverageBaseline.decay: must lie in [0, 1) (got {decay!r})")
        return cls(jnp.float32(0.0), jnp.int32(0), float(decay))

    def update(self, returns, mask=None) -> "MovingAverageBaseline":
        """Fold in the mean of `returns` (over the entries where `mask` is true, if given)."""
        returns = jnp.asarray(returns, jnp.float32)
        if mask is None:
            mean = jnp.mean(returns)
        else:
            m = jnp.asarray(mask, jnp.float32)
            mean = jnp.sum(returns * m) / jnp.maximum(jnp.sum(m), 1.0)
        new = jnp.where(self.count == 0, mean, self.decay * self.value + (1.0 - self.decay) * mean)
        return self.replace(value=new.astype(jnp.float32), count=self.count + 1)

    def advantages(self, returns) -> jax.Array:
        """returns - b (b held fixed: no gradient flows into it)."""
        return jnp.asarray(returns, jnp.float32) - lax.stop_gradient(self.value)
