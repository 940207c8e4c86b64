"""Where an a2c update's time goes (at --breakdown-batches).

Measured in one interleaved loop: the env-only scan (training/env_only.py), the a2c rollout alone
(the loop's own rollout program, the update's first half: `jitted_update(...).prepare`), for
MIND that program with the planned reward r_m switched off (its `use_planned` program input
False, as the reward ablation runs it), and the update. Then one step's parts, each jitted alone
at batch B and called T times (unfused, one dispatch per call: estimates that need not add up to
the rollout): `env.step`, `Agent.act` (perception CNN, the navigator, and for MIND the VAE encoder
and the imagery LSTM+MDN step), the perception CNN and the VAE encoder alone, `Agent.answer` (the
QA model: the rollout calls it once, after the scan, for the final answer), and for MIND the
planned reward's `Agent.answer_with_mental_image` (VAE decode + perception CNN on the mental
image + QA; the rollout runs it after the scan at the planner steps only, batched:
`mindjax.train.episodes.rollout_planned_rewards`) and its VAE decode alone.

JSON `breakdown` (the paper size; another size under `<size>.breakdown`): {variant: {B: {
  "update_s", "rollout_s", "rollout_without_r_m_s" (MIND),
  "measured_s": {"env_s", "rollout_networks_s" = rollout - env (Agent.act + QA (+ r_m) inside
  the rollout), "loss_grad_adam_s" = update - rollout, "planned_reward_s" = rollout - rollout
  without r_m (MIND)}, "measured_share_of_update" (each over update_s), "rollout_share",
  "compile_s" {"update", "rollout", "rollout_without_r_m": the first call of each: the rollout is
  the update's own program, compiled by the update's first call}, "repeat_s" {name: every time},
  "per_step_ms" {part: ms per call}, "per_update_s" {part: T * its ms per step (for the last two,
  what calling them at every step would cost)}, "share_of_update" (per_update_s / update_s),
  "parts_in_rollout" (the parts the rollout runs at every step), "parts_sum_s" (their per_update_s
  summed)}}}.
"""

from __future__ import annotations

import statistics
import time

import jax
import jax.numpy as jnp

from .common import Update, each_config
from .env_only import EnvOnly, EnvOnlyPool

from _common import block

NOTES = [
    "breakdown.per_step_ms: each part jitted alone (unfused, one dispatch per call): estimates; "
    "breakdown.measured_s are differences of whole rollouts / updates timed in one interleaved loop",
]


def rollout(u: Update, batch, inputs):
    """The update's rollout program on `batch` from the update's current state."""
    s = u.state
    return block(u.fn.prepare(s.params, None, s.key, s.step, u.frozen, batch, inputs))


def without_r_m(u: Update):
    """The update's program inputs with the planned reward switched off, or None where it is off
    already (or the variant has no mental images)."""
    if not (u.agent.config.uses_mind and u.ctx.config.rewards.use_planned):
        return None
    off = u.dp.replicate(jnp.asarray(False))
    return {**u.fn.inputs, "rewards": {**u.fn.inputs["rewards"], "use_planned": off}}


def per_step_parts(u: Update, env_only: EnvOnly, repeats):
    """ms per call of each part of one rollout step, at the update's batch, each jitted alone
    (unfused, one dispatch per call: estimates, not a partition of the rollout). Repeats
    interleaved over the parts."""
    agent, params = u.agent, u.params()
    b = u.data.batch_at(0).questions
    rgb = env_only.state.obs.rgb
    q = block(jax.jit(agent.encode_question)(params, b.tokens, b.token_mask))
    carry = agent.initial_carry(rgb.shape[:1])
    key = jax.random.key(3)
    T = env_only.T
    carry1, out = jax.jit(agent.act)(params, key, carry, rgb, q)  # a carry with a frame in its buffer
    parts = {
        "env_step": (env_only.step, (env_only.state, env_only.acts[0])),
        "act": (jax.jit(agent.act), (params, key, carry, rgb, q)),
        "perception": (jax.jit(agent.features), (params, rgb)),
        "answer": (jax.jit(agent.answer), (params, carry1, b.tokens, b.token_mask)),
    }
    if agent.config.uses_mind:
        parts["vae_encode"] = (jax.jit(agent.code), (params, rgb))
        parts["planned_reward"] = (jax.jit(agent.answer_with_mental_image),
                                   (params, carry1.frames, carry1.frame_mask, out.imagined, b.tokens, b.token_mask))
        parts["vae_decode"] = (jax.jit(agent.mental_image), (params, out.imagined))
    runs = {}
    for name, (fn, a) in parts.items():
        block(fn(*a))

        def run(fn=fn, a=a):
            out = None
            for _ in range(T):
                out = fn(*a)
            block(out)

        runs[name] = run
    times = {k: [] for k in runs}
    for _ in range(repeats):
        for name, run in runs.items():
            t0 = time.perf_counter()
            run()
            times[name].append(time.perf_counter() - t0)
    return {k: 1e3 * statistics.median(v) / T for k, v in times.items()}


def bench_breakdown(variant, size, batch, ds, args, env_only: EnvOnly):
    """Where an a2c update's time goes, measured in one interleaved loop: the env-only rollout,
    the rollout alone, for MIND the rollout without the planned reward r_m, and the update; then
    each part of a step, jitted alone."""
    u = Update("a2c", variant, size, batch, ds, args.max_actions)
    compile_s = {"update": u.first_call()[0]}  # its rollout program compiled with it
    inputs = {"rollout": u.fn.inputs}
    if without_r_m(u) is not None:
        inputs["rollout_without_r_m"] = without_r_m(u)
    for name, given in inputs.items():
        b, _ = u.next_batch()
        t0 = time.perf_counter()
        rollout(u, b, given)
        compile_s[name] = time.perf_counter() - t0
    times = {k: [] for k in ("env_only", *inputs, "update")}
    for _ in range(args.repeats):  # interleaved: the same machine load for all
        b, _ = u.next_batch()
        t0 = time.perf_counter()
        env_only.run_scan()
        times["env_only"].append(time.perf_counter() - t0)
        for name, given in inputs.items():  # from the state the update is about to start from
            t0 = time.perf_counter()
            rollout(u, b, given)
            times[name].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        u.run([b])
        times["update"].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    upd = med["update"]
    measured = {
        "env_s": med["env_only"],
        "rollout_networks_s": med["rollout"] - med["env_only"],  # agent.act + QA (+ r_m) inside the rollout
        "loss_grad_adam_s": upd - med["rollout"],
    }
    if "rollout_without_r_m" in med:
        measured["planned_reward_s"] = med["rollout"] - med["rollout_without_r_m"]
    parts = per_step_parts(u, env_only, args.repeats)
    T = env_only.T
    out = {
        "update_s": upd,
        "rollout_s": med["rollout"],
        **({"rollout_without_r_m_s": med["rollout_without_r_m"]} if "rollout_without_r_m" in med else {}),
        "measured_s": measured,
        "measured_share_of_update": {k: v / upd for k, v in measured.items()},
        "rollout_share": med["rollout"] / upd,
        "compile_s": compile_s,
        "repeat_s": times,
        "per_step_ms": parts,
        "per_update_s": {k: T * v / 1e3 for k, v in parts.items()},
        "share_of_update": {k: T * v / 1e3 / upd for k, v in parts.items()},
        "parts_in_rollout": ["env_step", "act"],
    }
    out["parts_sum_s"] = sum(out["per_update_s"][k] for k in out["parts_in_rollout"])
    return out


def run(args, ds, sizes, variants, batches, env_only: EnvOnlyPool) -> dict:
    """{size: {variant: {B: the breakdown entry}}}."""
    return each_config(
        sizes, variants, batches, lambda v, size, b: bench_breakdown(v, size, b, ds, args, env_only.get(b, v, size)),
        lambda size, v, b, d: f"breakdown {size} {v} B={b} of {d['update_s']:.2f} s: rollout {d['rollout_s']:.2f} s; "
        + ", ".join(f"{k} {x:.2f}" for k, x in d["measured_s"].items())
        + "; per step ms " + ", ".join(f"{k} {x:.1f}" for k, x in d["per_step_ms"].items()))
