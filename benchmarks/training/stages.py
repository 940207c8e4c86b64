"""The per-stage page: every stage's update and the shares of its parts (at --stage-batches).

For each stage (--stages), variant (perception, vae, imagery and qa hold no navigator, so they run
for the last --variants entry only; a stage that trains a model the variant lacks, vae and imagery
without MIND, is skipped), batch, and, where the stage has frozen inputs, the cached and the
uncached path: updates/s, frames/s (`Stage.frames`: frames the update reads, rendered or from the
cache), compile_s (first call), and the `share` of the update's median time of each of its parts,
jitted alone and timed in one interleaved loop with it:
  - render: the frames the update renders, rendered alone (0 on the cached path); for a2c and
    reinforce the env-only rollout of the same batch (physics + camera + reward);
  - frozen_models: `stage.prepare` minus render: the frozen encoders on the rendered frames (or
    the gathers from the cache); for a2c and reinforce the networks acting in the rollout
    (perception, navigator, for MIND the VAE encoder, imagery step and planned reward, the QA
    answer), forward only; for those two `prepare` is the loop's own rollout program;
  - trained_models: the loss's value and gradient with respect to the trained models;
  - optimiser: global-norm clip + Adam + apply_updates;
  - other: the update minus prepare, gradient and optimiser: what fusing them in one program
    saves (negative) or costs, and after_update.

JSON `stages`: {size: {stage: {variant: {B: {path ("cached" / "uncached", or "update" for a stage
without frozen inputs): {"updates_per_s", "frames_per_s", "update_s", "compile_s",
"compiled_before", "frames_per_update", "frames_rendered_per_update", "parts_s" {"render_s",
"frozen_models_s", "trained_models_s", "optimiser_s", "other_s"}, "share" {the same parts without
"_s", each over update_s}, "prepare_s", "repeat_s" {part: every time}, and on the cached path
"cache_build_s", "cache_mb"}}}}}}. JSON `stages_markdown`: the same as a Markdown table (also
written to --markdown FILE); a compile time marked * is one run of a program compiled before.
"""

from __future__ import annotations

import statistics
import time

import jax
import jax.numpy as jnp
import optax

from mindjax.train.agent import VARIANT_MODELS
from mindjax.train.registry import PRETRAIN_STAGES, STAGE_DEFS
from mindjax.train.stage import make_optimizer, make_prepare, render_poses

from .common import RL_STAGES, Update, timed_calls
from .env_only import EnvOnlyPool

from _common import block, log


def prepare_program(u: Update):
    """`(params, extra, key, step, frozen, batch) -> Data` of the update: the loop's own rollout
    program where the update has one, else the stage's prepare jitted alone."""
    if u.fn.prepare is not None:
        return lambda params, extra, key, step, frozen, batch: u.fn.prepare(
            params, None, key, step, frozen, batch, u.fn.inputs)
    return jax.jit(make_prepare(u.stage.prepare, u.ctx))


def bench_stage_parts(stage_name, variant, size, batch, ds, args, cache, env_only=None):
    """One stage's update and its parts at one batch, the parts jitted alone and timed in one
    interleaved loop with the update: rendering (for a2c / reinforce the env-only rollout: physics +
    camera + reward), the update's prepare (rendering + the frozen models; for RL the rollout with
    the networks acting), the loss's value and gradient with respect to the trained models, and the
    optimiser (clip + Adam + apply). Shares of the update: render, frozen models (prepare -
    render; for RL the acting networks), trained models (loss + gradient), optimiser, and what is
    left (update - prepare - gradient - optimiser: fusion across the parts, after_update)."""
    u = Update(stage_name, variant, size, batch, ds, args.max_actions, cache=cache)
    compile_s, compiled_before = u.first_call()
    ctx, stage = u.ctx, u.stage
    key = jax.random.key(5)
    b, _ = u.next_batch()
    frozen = u.frozen
    prep = prepare_program(u)
    data = block(prep(u.state.params, u.state.extra, u.state.key, u.state.step, frozen, b))

    def value_grad(trained, data, extra, key):
        return jax.value_and_grad(lambda t: stage.loss(ctx, {**frozen, **t}, extra, data, key)[:2], has_aux=True)(trained)

    grad = jax.jit(value_grad)
    optimizer = make_optimizer(ctx.config)

    def opt_step(grads, opt_state, trained):
        updates, opt_state = optimizer.update(grads, opt_state, trained)
        return optax.apply_updates(trained, updates), opt_state

    opt = jax.jit(opt_step)
    grads = block(grad(u.state.params, data, u.state.extra, key)[1])
    if stage_name in RL_STAGES:
        render = env_only.run_scan
        rendered = env_only.B * env_only.T
    elif b.cache is not None:
        render, rendered = None, 0
    else:  # the frames the update renders: frames-per-update poses of the batch's questions
        k = u.frames // batch
        bb = b.questions
        poses = bb.poses[:, :k] if bb.poses.shape[1] >= k else jnp.resize(bb.poses, (batch, k, 3))
        rend = jax.jit(lambda scene, poses: render_poses(scene, poses, ctx.camera).rgb)
        block(rend(bb.scene, poses))
        render, rendered = (lambda: block(rend(bb.scene, poses))), batch * k
    # the update donates its state: each part reads the state of the moment
    runs = {
        "prepare": lambda: block(prep(u.state.params, u.state.extra, u.state.key, u.state.step, frozen, b)),
        "grad": lambda: block(grad(u.state.params, data, u.state.extra, key)),
        "optimiser": lambda: block(opt(grads, u.state.opt_state, u.state.params)),
    }
    if render is not None:
        runs["render"] = render
    timed_calls(runs)  # warm-up
    times = {k: [] for k in (*runs, "update")}
    for _ in range(args.repeats):  # interleaved: the same machine load for all
        for name, t in timed_calls(runs).items():
            times[name].append(t)
        bt = u.next_batch()[0]
        t0 = time.perf_counter()
        u.run([bt])
        times["update"].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    upd = med["update"]
    render_s = med.get("render", 0.0)
    parts = {"render_s": render_s, "frozen_models_s": med["prepare"] - render_s, "trained_models_s": med["grad"],
             "optimiser_s": med["optimiser"]}
    parts["other_s"] = upd - med["prepare"] - med["grad"] - med["optimiser"]
    return {
        "updates_per_s": 1.0 / upd,
        "frames_per_s": u.frames / upd,
        "update_s": upd,
        "compile_s": compile_s,
        "compiled_before": compiled_before,
        "frames_per_update": u.frames,
        "frames_rendered_per_update": rendered,
        "parts_s": parts,
        "share": {k[:-2]: v / upd for k, v in parts.items()},
        "prepare_s": med["prepare"],
        "repeat_s": times,
        **({"cache_build_s": u.cache_build_s, "cache_mb": u.data.cache.nbytes / 2**20} if u.cache_build_s else {}),
    }


def variants_of(stage_name, variants) -> list[str]:
    """The variants the page runs a stage for: one (the last given) for a stage without a
    navigator; none that lacks a model the stage trains (only MIND has a world model)."""
    own = [v for v in variants if not set(STAGE_DEFS[stage_name].trains) - set(VARIANT_MODELS[v])]
    return [v for v in own if stage_name not in PRETRAIN_STAGES or v == variants[-1]]


def run(args, ds, sizes, variants, stages, batches, env_only: EnvOnlyPool) -> dict:
    """The JSON `stages`."""
    out = {}
    for size in sizes:
        for stage_name in stages if batches else []:
            for variant in variants_of(stage_name, variants):
                for b in batches:
                    cached_paths = (True, False) if STAGE_DEFS[stage_name].frozen_frames is not None else (False,)
                    eo = env_only.get(b, variant, size) if stage_name in RL_STAGES else None
                    for cached in cached_paths:
                        t0 = time.perf_counter()
                        path = ("cached" if cached else "uncached") if len(cached_paths) == 2 else "update"
                        r = bench_stage_parts(stage_name, variant, size, b, ds, args, cached, eo)
                        out.setdefault(size, {}).setdefault(stage_name, {}).setdefault(
                            variant, {}).setdefault(str(b), {})[path] = r
                        log(f"{stage_name} {size} {variant} B={b} {path}: {r['updates_per_s']:.2f} upd/s, "
                            f"{r['frames_per_s']:.0f} frames/s, compile {r['compile_s']:.1f} s; shares "
                            + ", ".join(f"{k} {v:.2f}" for k, v in r["share"].items())
                            + f" [{time.perf_counter() - t0:.0f} s]")
    return out


def table(stages: dict) -> str:
    """The per-stage page as Markdown: one row per (size, stage, variant, batch, path)."""
    head = ("| size | stage | variant | batch | path | updates/s | frames/s | compile s | render | frozen | trained "
            "| optimiser | other |")
    rows = [head, "|---" * 13 + "|"]
    for size, per_stage in stages.items():
        for stage_name, per_variant in per_stage.items():
            for variant, per_b in per_variant.items():
                for b, paths in per_b.items():
                    for path, r in paths.items():
                        sh = r["share"]
                        compiled = f"{r['compile_s']:.1f}" + ("*" if r["compiled_before"] else "")
                        rows.append(f"| {size} | {stage_name} | {variant} | {b} | {path} | {r['updates_per_s']:.2f} "
                                    f"| {r['frames_per_s']:.0f} | {compiled} | {sh['render']:.2f} "
                                    f"| {sh['frozen_models']:.2f} | {sh['trained_models']:.2f} "
                                    f"| {sh['optimiser']:.2f} | {sh['other']:.2f} |")
    return "\n".join(rows)
