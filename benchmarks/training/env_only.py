"""The env-only baseline of the a2c update: the env alone stepping the update's batch.

At each a2c batch B: the same houses and spawns as the a2c batch, `jax.vmap(env.step)` of the a2c
stage's env (`mindjax.train.rl.env_for`) for T = a2c.max_actions steps with random forward / turn
actions drawn up front (never stop, as in benchmarks/env_step.py: physics + camera + geodesic
reward per step), timed two ways: in one `lax.scan` ("scan", the way the rollout runs it) and
benchmarks/env_step.py's way, the compiled vmapped step called once per step from Python
("per_call"). The a2c benchmark times both before each timed update (interleaved, so all three
see the same machine load); the per-stage page's a2c and reinforce rows time the scan as their
`render` part.

JSON `env_only`: {B: {"steps" (T), "batch" (B), "steps_per_s" (B * T / median scan seconds),
"rollout_s" (that median), "ms_per_step", "scan_compile_s" (first call: trace + compile + run),
"repeat_s" (every timed scan, over all the configs that timed it), "per_call": {"steps_per_s",
"rollout_s", "ms_per_step", "compile_s", "repeat_s"}}}.
"""

from __future__ import annotations

import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from mindjax.actions import FORWARD, TURN_LEFT, TURN_RIGHT
from mindjax.data.spawns import SPAWN_LEVELS
from mindjax.sim.env import make_episode
from mindjax.train import rl
from mindjax.train.episodes import sample_levels, spawn_episodes

from .common import Update

from _common import block


def a2c_start(u: Update):
    """The env, the reset states and T random actions of an a2c update's batch (its first batch)."""
    env = rl.env_for(u.ctx)
    b = u.data.batch_at(0).questions
    key = jax.random.key(0)
    allowed = tuple(SPAWN_LEVELS.index(s) for s in u.ctx.config.spawn_levels)
    eps = spawn_episodes(b, sample_levels(key, b, allowed))
    ep = jax.jit(jax.vmap(make_episode))(eps.scene, eps.start_pose, eps.target_xy)
    B = eps.start_pose.shape[0]
    state = block(jax.jit(jax.vmap(env.reset))(jax.random.split(key, B), eps.scene, ep))
    T = env.config.max_actions
    rng = np.random.default_rng(0)
    acts = jnp.asarray(rng.choice([FORWARD, FORWARD, TURN_LEFT, TURN_RIGHT], size=(T, B)), jnp.int32)
    return env, state, block(acts)


class EnvOnly:
    """env.step of the a2c env, vmapped over the batch, T steps: in a lax.scan (one call), and
    called step by step from Python as benchmarks/env_step.py does."""

    def __init__(self, u: Update):
        self.env, self.state, self.acts = a2c_start(u)
        self.T, self.B = self.acts.shape
        step = jax.vmap(self.env.step)

        def rollout(state, acts):
            def body(s, a):
                s = step(s, a)
                return s, s.reward
            return jax.lax.scan(body, state, acts)  # the whole final state out: nothing is dead code

        t0 = time.perf_counter()
        self.scan = jax.jit(rollout)
        block(self.scan(self.state, self.acts))
        self.scan_compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        self.step = jax.jit(step)
        block(self.step(self.state, self.acts[0]))
        self.step_compile_s = time.perf_counter() - t0
        self.acts_list = block(list(self.acts))
        self.run_per_call()  # warm-up
        self.times = {"scan": [], "per_call": []}  # every timed rollout, over all the configs

    def run_scan(self):
        block(self.scan(self.state, self.acts))

    def run_per_call(self):
        s = self.state
        for a in self.acts_list:
            s = self.step(s, a)
        block(s)

    def baselines(self):
        """{name: callable} for timed_updates."""
        return {"scan": self.run_scan, "per_call": self.run_per_call}

    def record(self, times):
        for k, v in times.items():
            self.times[k].extend(v)

    def summary(self):
        n = self.B * self.T
        scan_s, call_s = statistics.median(self.times["scan"]), statistics.median(self.times["per_call"])
        return {
            "steps": self.T, "batch": self.B,
            "steps_per_s": n / scan_s, "rollout_s": scan_s, "ms_per_step": 1e3 * scan_s / self.T,
            "scan_compile_s": self.scan_compile_s, "repeat_s": self.times["scan"],
            "per_call": {"steps_per_s": n / call_s, "rollout_s": call_s,
                         "ms_per_step": 1e3 * call_s / self.T, "compile_s": self.step_compile_s,
                         "repeat_s": self.times["per_call"]},
        }


class EnvOnlyPool:
    """One EnvOnly per batch size, built the first time a benchmark asks (from that benchmark's
    a2c config: the env and the spawns do not depend on the variant nor the agent's size)."""

    def __init__(self, ds, max_actions):
        self.ds, self.max_actions, self.by_batch = ds, max_actions, {}

    def get(self, batch, variant, size) -> EnvOnly:
        if batch not in self.by_batch:
            self.by_batch[batch] = EnvOnly(Update("a2c", variant, size, batch, self.ds, self.max_actions))
        return self.by_batch[batch]

    def summary(self) -> dict:
        """The JSON `env_only`: only the batches that have timed rollouts."""
        return {str(b): e.summary() for b, e in self.by_batch.items() if e.times["scan"]}
