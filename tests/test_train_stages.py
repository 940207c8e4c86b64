"""The seven training stages end to end on the tiny dataset: losses fall, the BC curriculum, stage
order, the agent variants, the reward switches, and the rewards of a scripted rollout.

Most tests read one fixture run (`mind_run`, tests/conftest.py): the small `mind` agent trained
through every stage once, in order, logged at every update. Compiling the updates is what
costs; a test that trains again reuses a config already compiled where it can.
"""

import dataclasses
import functools
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import train_helpers as th
from mindjax.actions import FORWARD
from mindjax.train.agent import Agent
from mindjax.train import bc
from mindjax.train.bc import BCStageConfig, curriculum_update
from mindjax.train.checkpoint import CheckpointConfigError
from mindjax.train.dagger import DAggerStageConfig
from mindjax.train.episodes import run_episodes, spawn_episodes
from mindjax.train.batches import BatchSampler
from mindjax.train.loop import INIT_STREAM, build_stage, camera_for, run_stage, train_stage
from mindjax.train.parallel import DataParallel
from mindjax.train.registry import STAGE_DEFS, STAGES
from mindjax.train.restore import StageOrderError, load_stage_params, template_state
from mindjax.train.rewards import RewardConfig
from mindjax.train.stage import StageContext
from mindjax.sim.env import EnvConfig, EQAEnv


def _series(run, stage, key):
    return np.array([r[key] for r in th.metrics(run, stage)], np.float64)


# ----------------------------------------------------------------------------- first what needs no fixture run
# (an xdist worker runs these while the other one trains the fixture run)


def _jit_curriculum(cfg, max_level):
    return jax.jit(lambda extra, acc, step: curriculum_update(extra, acc, step, cfg, max_level)[:2])


def _extra(level, s=0.0, c=0):
    return bc.Extra.at(level)._replace(acc_sum=jnp.float32(s), acc_count=jnp.int32(c))


def test_curriculum_update_rule():
    cfg = BCStageConfig(curriculum_start=5, curriculum_step=5, master_accuracy=0.8, check_every=3)
    upd = _jit_curriculum(cfg, max_level=17)
    e = _extra(5)
    # steps 1, 2: folded into the window, no check
    for step, acc in ((1, 1.0), (2, 1.0)):
        e, mastered = upd(e, jnp.float32(acc), jnp.int32(step))
        assert not bool(mastered) and int(e.level) == 5
    assert int(e.acc_count) == 2 and float(e.acc_sum) == 2.0
    # step 3 checks: mean(1, 1, 0.4) = 0.8 >= 0.8 -> back off 5 actions; the window is reset
    e, mastered = upd(e, jnp.float32(0.4), jnp.int32(3))
    assert bool(mastered) and int(e.level) == 10
    assert int(e.acc_count) == 0 and float(e.acc_sum) == 0.0
    # next window: mean(1, 1, 0.3) < 0.8 -> stays, window reset all the same
    for step, acc in ((4, 1.0), (5, 1.0), (6, 0.3)):
        e, mastered = upd(e, jnp.float32(acc), jnp.int32(step))
    assert not bool(mastered) and int(e.level) == 10 and int(e.acc_count) == 0 and float(e.acc_sum) == 0.0
    # a perfect accuracy only counts at a check step
    e, mastered = upd(e, jnp.float32(1.0), jnp.int32(7))
    assert not bool(mastered) and int(e.level) == 10
    # mastered twice more: 15, then capped at max_level 17 (not 20), and it stays there
    levels = []
    for step in range(8, 16):
        e, mastered = upd(e, jnp.float32(1.0), jnp.int32(step))
        levels.append(int(e.level))
    assert levels == [10, 15, 15, 15, 17, 17, 17, 17]
    assert e.level.dtype == jnp.int32 and e.acc_sum.dtype == jnp.float32 and e.acc_count.dtype == jnp.int32


def test_curriculum_runs_under_vmap():
    cfg = BCStageConfig(curriculum_start=5, curriculum_step=5, master_accuracy=0.5, check_every=1)
    e = jax.vmap(bc.Extra.at)(jnp.array([5, 5, 195]))
    new, mastered, _ = jax.vmap(lambda x, a: curriculum_update(x, a, jnp.int32(1), cfg, 200))(e, jnp.array([0.4, 0.6, 0.9]))
    np.testing.assert_array_equal(new.level, [5, 10, 200])
    np.testing.assert_array_equal(mastered, [False, True, True])


@pytest.mark.parametrize("share", [1.0, -0.1, "half", True])
def test_bc_recovery_share_out_of_range_names_the_field(share):
    with pytest.raises(ValueError, match="BCStageConfig.recovery_share"):
        BCStageConfig(recovery_share=share)
    BCStageConfig(recovery_share=0)


@pytest.mark.parametrize("cls", [BCStageConfig, DAggerStageConfig])
def test_bc_segments_count_from_names_the_field(cls):
    with pytest.raises(ValueError, match=f"{cls.__name__}.count_from"):
        cls(count_from="end")
    assert cls().count_from == "arrival" and cls(count_from="stop").count_from == "stop"


@pytest.mark.parametrize("schedule", ["constant", "cosine"])
def test_stage_learning_rate_schedule(schedule):
    """make_optimizer's step size at update t: lr throughout, or lr (1 + cos(pi t / steps)) / 2 with
    "cosine" (Adam's first step on a constant gradient moves each parameter by the step size)."""
    from mindjax.train.stage import StageConfig, make_optimizer

    cfg = StageConfig(lr=0.01, steps=10, grad_clip=1e6, lr_schedule=schedule)
    opt = make_optimizer(cfg)
    p = {"w": jnp.zeros(3)}
    st = opt.init(p)
    g = {"w": jnp.ones(3)}
    moved = []
    for _ in range(10):
        u, st = opt.update(g, st, p)
        moved.append(-float(u["w"][0]))
    t = np.arange(10)
    want = np.full(10, 0.01) if schedule == "constant" else 0.01 * (1 + np.cos(np.pi * t / 10)) / 2
    np.testing.assert_allclose(moved, want, rtol=1e-4, atol=1e-9)
    with pytest.raises(ValueError, match="StageConfig.lr_schedule"):
        StageConfig(lr_schedule="linear")
    # the jitted update's key keeps the run's step budget when the schedule reads it
    from mindjax.train.programs import update_context

    ctx = StageContext(Agent(th.run_config("mind").agent), cfg, None)
    assert update_context(ctx).config.steps == (StageConfig.steps if schedule == "constant" else 10)


def test_curriculum_patience_advances_a_level_held_too_long():
    cfg = BCStageConfig(curriculum_start=5, curriculum_step=5, master_accuracy=0.9, check_every=2, level_patience=3)
    upd = jax.jit(lambda extra, acc, step: curriculum_update(extra, acc, step, cfg, 200))
    e, log = _extra(5), []
    for step in range(1, 15):  # accuracy 0.5: never mastered; checks at steps 2, 4, 6, ...
        e, mastered, forced = upd(e, jnp.float32(0.5), jnp.int32(step))
        assert not bool(mastered)
        log.append((int(e.level), bool(forced)))
    # the 3rd check at one level (steps 6, 12) backs off; the hold count restarts at the new level
    assert [lv for lv, _ in log] == [5] * 5 + [10] * 6 + [15] * 3
    assert [s + 1 for s, (_, f) in enumerate(log) if f] == [6, 12]
    # with patience 0 (the default) only mastery advances
    cfg0 = BCStageConfig(curriculum_start=5, curriculum_step=5, master_accuracy=0.9, check_every=2)
    e = _extra(5)
    for step in range(1, 15):
        e, _, forced = curriculum_update(e, jnp.float32(0.5), jnp.int32(step), cfg0, 200)
        assert not bool(forced)
    assert int(e.level) == 5


@functools.lru_cache(maxsize=None)
def _bc_prepare(spawn, window, count_from="arrival"):
    """bc.prepare of the blindfold agent (no frames to render: only the segment's actions and mask)."""
    cfg = th.run_config("blindfold")
    agent = Agent(cfg.agent)
    ctx = StageContext(agent, dataclasses.replace(cfg.bc, window=window, spawn=spawn, count_from=count_from, cache=False),
                       camera_for(cfg.agent), path_length=200)
    params = agent.init(jax.random.key(0), ("question", "navigator"))
    return jax.jit(lambda b, k, level: bc.prepare(ctx, params, bc.init_extra(ctx, params)._replace(level=level), b, k)), ctx


def _final_turns(actions, n):
    """NumPy reference: the actions after a path's last forward (its turns on the spot and stop)."""
    fwd = np.flatnonzero(actions[:n] == FORWARD)
    return n - (fwd[-1] + 1 if len(fwd) else 0)


@pytest.mark.parametrize("spawn,count_from", [("uniform", "arrival"), ("level", "arrival"), ("uniform", "stop"),
                                              ("level", "stop")])
def test_bc_segments_start_fresh_and_end_with_the_stop(ds, spawn, count_from):
    """At every curriculum level (below, at and beyond the window) every valid path's segment is
    the expert's last actions, stop included: counted from the stop, the last d with
    d = min(level, n, window) for spawn "level" and d drawn from 1 .. that for "uniform" (each value
    appears); counted from the arrival (the default), the final turns on the spot and the stop plus
    d actions before them, d capped so that the segment fits the window: a segment starts inside
    the final turns only where they alone fill the window."""
    W = 12
    prep, _ = _bc_prepare(spawn, W, count_from)
    batch = BatchSampler(ds, 8, 0).batch_at(0)
    b = jax.device_get(batch.questions)
    n = b.action_mask.sum(1)
    tails = [_final_turns(b.actions[i], n[i]) if count_from == "arrival" else 0 for i in range(len(n))]
    assert count_from == "stop" or any(0 < t < W - 3 for t, v in zip(tails, b.valid) if v)
    for level in (3, W, 40):
        seen = [set() for _ in n]
        for k in range(12):
            d = jax.device_get(prep(batch, jax.random.key(k), jnp.int32(level)))
            mask, acts = np.asarray(d.mask).T, np.asarray(d.actions).T  # (B, W)
            for i in np.flatnonzero(b.valid):
                tail = tails[i]
                top = max(min(level, n[i] - tail, W - tail), 1)
                length = int(mask[i].sum())
                assert mask[i, :length].all() and not mask[i, length:].any()
                np.testing.assert_array_equal(acts[i, :length], b.actions[i, n[i] - length:n[i]])
                assert acts[i, length - 1] == bc.STOP
                if spawn == "level":
                    assert length == min(tail + top, n[i], W), (level, length, tail, top)
                else:
                    assert min(tail + 1, n[i], W) <= length <= min(tail + top, n[i], W), (level, length, tail, top)
                if tail < min(n[i], W):
                    assert length > tail  # the segment starts before the final turns
                seen[i].add(length - tail)
        if spawn == "uniform":
            for i in np.flatnonzero(b.valid):
                if max(min(level, n[i] - tails[i], W - tails[i]), 1) == 3 and tails[i] + 3 <= min(n[i], W):
                    assert seen[i] == {1, 2, 3}, seen[i]


def test_bc_losses_weigh_the_expert_s_inflections(ds):
    """The planner and controller cross-entropies are means weighted by inflection_weight where the
    expert's action changes (NumPy reference on the same replay), and the weight matters."""
    prep, ctx = _bc_prepare("level", 12)
    batch = BatchSampler(ds, 8, 0).batch_at(0)
    agent = ctx.agent
    params = agent.init(jax.random.key(0), ("question", "navigator"))
    data = prep(batch, jax.random.key(0), jnp.int32(12))
    q = agent.encode_question(params, data.tokens, data.token_mask)
    rep = jax.device_get(agent.replay(params["navigator"], q, data.feats, data.minds, data.actions))
    a, mask = np.asarray(data.actions), np.asarray(data.mask)
    planned, asked = rep.planned & mask, ~rep.forced & mask
    prev = np.concatenate([np.full_like(a[:1], -1), a[:-1]], 0)
    w = np.where(a != prev, ctx.config.inflection_weight, 1.0)
    assert ctx.config.inflection_weight != 1.0 and (a == prev)[mask].any()

    def ce(logits, labels):
        lp = logits - np.log(np.exp(logits - logits.max(-1, keepdims=True)).sum(-1, keepdims=True)) - logits.max(-1, keepdims=True)
        return -np.take_along_axis(lp, labels[..., None], -1)[..., 0]

    want_p = (ce(rep.planner_logits, a) * w * planned).sum() / (w * planned).sum()
    want_c = (ce(rep.controller_logits, (~planned).astype(int)) * w * asked).sum() / (w * asked).sum()
    total, terms, _ = bc.loss(ctx, params, bc.init_extra(ctx, params), data, None)
    np.testing.assert_allclose([terms["planner_ce"], terms["controller_ce"]], [want_p, want_c], rtol=1e-5)
    np.testing.assert_allclose(total, want_p + want_c, rtol=1e-5)
    plain_c = (ce(rep.controller_logits, (~planned).astype(int)) * asked).sum() / asked.sum()
    assert abs(want_c - plain_c) > 1e-4


def test_stage_out_of_order_names_the_missing_stage(tiny, tmp_path):
    cfg = th.run_config("mind")
    with pytest.raises(StageOrderError, match="'perception'"):
        run_stage("bc", tiny, str(tmp_path / "fresh"), cfg, steps=2, quiet=True)
    with pytest.raises(StageOrderError, match="'vae'"):
        run_stage("imagery", tiny, str(tmp_path / "fresh"), cfg, steps=2, quiet=True)


def test_blindfold_bc_needs_no_perception(tiny, tmp_path):
    cfg = th.run_config("blindfold")
    run = tmp_path / "blind"
    entry = run_stage("bc", tiny, str(run), cfg, steps=3, quiet=True)
    assert entry["final_step"] == 3 and math.isfinite(entry["final_losses"]["loss"])
    assert list(th.summary(run)) == ["bc"]


def test_expert_rollout_rewards(ds):
    """An expert-driven rollout from T-10: r_f at the last step is exactly 1 + lambda_f max(N_max - n, 0)
    for a right answer and 0 for a wrong one (and 0 at every other step); r_p sums to d_0 - d_T."""
    cfg = th.run_config("pacman")
    agent = Agent(cfg.agent)
    params = agent.init(jax.random.key(3))
    T = 40  # T-10 is 10 actions from the target's position, then the turns on the spot and the stop
    env = EQAEnv(EnvConfig(camera=camera_for(cfg.agent), max_actions=T))
    batch = BatchSampler(ds, 4, seed=0).batch_at(0).questions
    eps = spawn_episodes(batch, jnp.zeros(4, jnp.int32))  # T-10
    # 0.25: the products are exact in float32; N_max lies inside the expert's episode lengths here,
    # so both sides of max(N_max - n, 0) are taken
    lengths = np.sort(np.asarray((eps.expert_actions >= 0).sum(1)))
    assert lengths[0] < lengths[-1] and lengths[0] >= 11, lengths
    rewards = RewardConfig(lambda_f=0.25, n_max=int(lengths[0]) + 1)
    roll = jax.jit(functools.partial(run_episodes, agent, env, rewards=rewards, driver="expert"))
    key = jax.random.key(4)
    first = roll(params, key, eps)
    # the answers the agent gives; make items 0 and 2 right, 1 and 3 wrong (the expert's path does
    # not depend on the answer, so the rollout repeats exactly)
    said = np.argmax(np.asarray(first.final_logits), -1)
    A = cfg.agent.qa.num_answers
    answer = np.where(np.arange(4) % 2 == 0, said, (said + 1) % A)
    traj = jax.device_get(roll(params, key, dataclasses.replace(eps, answer=jnp.asarray(answer, jnp.int32))))
    np.testing.assert_array_equal(traj.actions, jax.device_get(first.actions))
    valid = np.asarray(eps.valid)
    assert valid.all()
    np.testing.assert_array_equal(traj.correct, [True, False, True, False])

    n = np.asarray(traj.n_actions)
    np.testing.assert_array_equal(n, (np.asarray(eps.expert_actions) >= 0).sum(1))  # the stored path from the spawn
    done = np.asarray(traj.done)
    assert (done.sum(0) == 1).all(), "every episode ends exactly once"
    assert traj.stopped.all() and (n < T).all(), "the expert stops from T-10 within the budget"
    bonus = np.float32(1) + np.float32(0.25) * np.maximum(np.float32(rewards.n_max) - n.astype(np.float32), 0)
    want = np.where(np.asarray(traj.correct), bonus, np.float32(0))
    last = np.argmax(done, 0)
    np.testing.assert_array_equal(last + 1, n)
    np.testing.assert_array_equal(traj.r_f[last, np.arange(4)], want)  # exactly
    assert (np.where(done, 0.0, traj.r_f) == 0).all()
    assert (traj.r_m == 0).all()  # a scripted navigator takes no planner steps
    # progressive reward: the geodesic distances telescope
    d = np.asarray(traj.dist)
    np.testing.assert_allclose(traj.r_p.sum(0), d[0] - d[n, np.arange(4)], rtol=1e-5, atol=1e-5)
    assert (traj.r_p[~np.asarray(traj.active)] == 0).all()
    assert (d[0] >= d[n, np.arange(4)]).all() and (d[0] > d[n, np.arange(4)]).any(), "the expert comes closer"


# ----------------------------------------------------------------------------- the fixture run


def test_every_stage_logged_each_update_once_and_checkpointed(mind_run):
    summary = th.summary(mind_run)
    assert sorted(summary) == sorted(STAGES)
    for s in STAGES:
        recs = th.metrics(mind_run, s)
        assert [r["step"] for r in recs] == list(range(1, th.RUN_STEPS[s] + 1)), s
        assert summary[s]["final_step"] == th.RUN_STEPS[s]
        assert all(r["frames_per_s"] > 0 for r in recs)
        assert os.path.isdir(os.path.join(mind_run, "checkpoints", s, str(th.RUN_STEPS[s]))), s



def test_every_stage_moves_every_model_it_trains(mind_run):
    """Each stage's final parameters differ, model by model, from those it started from (its fresh
    initialisation, or the stage it starts from): a stage trained at lr 0 fails here."""
    from mindjax.train.checkpoint import params_sha256

    cfg = th.run_config("mind")
    for s in STAGES:
        st = STAGE_DEFS[s]
        ctx = StageContext(Agent(cfg.agent), cfg.stage(s), camera_for(cfg.agent))
        start = template_state(st, ctx, jax.random.fold_in(jax.random.key(0), INIT_STREAM)).params  # as run_stage, seed 0
        if st.init_from:
            start = load_stage_params([mind_run], st.init_from, cfg, ctx.camera, st.trains)
        final = load_stage_params([mind_run], s, cfg, ctx.camera, st.trains)
        for m in st.trains:
            assert params_sha256(jax.device_get(final[m])) != params_sha256(jax.device_get(start[m])), (s, m)
        assert th.summary(mind_run)[s]["params_sha256"] == params_sha256(jax.device_get(final))


def _fixed_batch_updates(ds, run, stage, cfg, n, folder, batch_index=0):
    """`n` updates of `stage` on its first batch with the update's randomness held fixed
    (state.step reset to 0 before each: the same frames, noise and rollout keys), built by
    build_stage as run_stage builds it (so the run's compiled update is reused) in a fresh run
    folder taking its frozen models (and a2c its start) from `run`."""
    with build_stage(stage, ds, str(folder), cfg, init_from=str(run)) as built:
        state, dp = built.state, built.dp
        batch = dp.shard(built.batches.batch_at(batch_index))
        out = []
        for _ in range(n):  # (the state is donated: a new step array each time)
            state, terms, m = built.update(state.replace(step=dp.replicate(jnp.int32(0))), built.frozen, batch)
            out.append(jax.device_get({**terms, **m}))
    return out


def test_vae_loss_decreases_on_a_fixed_batch(ds, mind_run, tmp_path):
    # The VAE's logged loss cannot show it: the reconstruction error is a sum over 64x64x3 pixels
    # that swings from one batch of frames to the next by more than many updates gain. On one
    # batch, with the update's randomness fixed, the same update (the run's config: 16 frames, lr
    # 1e-3) must fit it: every update lowers the loss, by 12% over 24 updates (measured). Whether
    # the VAE learned anything that holds on other frames: tests/test_learning.py.
    ms = _fixed_batch_updates(ds, mind_run, "vae", th.run_config("mind"), 24, tmp_path / "vae")
    loss = np.array([m["loss"] for m in ms])
    assert np.isfinite(loss).all()
    assert (np.diff(loss) < 0).all(), loss.round(1).tolist()
    assert loss[-3:].mean() < 0.95 * loss[:3].mean(), loss.round(1).tolist()


# what an a2c update's rollout reports: equal values at two updates mean the same episodes
EPISODE_KEYS = ("return", "r_p", "r_m", "r_f", "episode_length", "stop_rate", "d_T")


def test_a2c_value_loss_decreases_on_a_fixed_batch(ds, mind_run, tmp_path):
    # The actor-critic loss is no quantity that must fall: the policy term moves with the sampled
    # episodes and its sign with the advantages, and over the run's fresh batches of 4 episodes
    # not even the value loss falls reliably. What must fall is the critic's regression on fixed
    # episodes: one batch, the rollout's randomness fixed. The episodes then stay the same until
    # the updated policy samples another action somewhere (runs of 4 to 10 updates at lr 1e-3,
    # depending on the host's floating point). While they do, the regression must make its way down:
    # at least a third off the run's first value, and no update raises it by more than a twentieth
    # of that value. Strict monotonicity is no property of Adam near a minimum it has reached (it
    # steps on by about lr per parameter, so a converged loss wobbles by float noise, up on some
    # hosts: 0.0274, 0.0169, 0.0132, 0.0133, 0.0141); a sign error in the critic's loss or gradient
    # makes the loss climb from the first update.
    ms = _fixed_batch_updates(ds, mind_run, "a2c", th.run_config("mind"), 12, tmp_path / "a2c")
    v = np.array([m["value_loss"] for m in ms])
    assert np.isfinite(v).all() and v[0] > 0
    # the longest run of consecutive updates that rolled out the same episodes (the first update
    # may already flip a sample where the bc policy is near a decision boundary)
    runs, start = [], 0
    for i in range(1, len(ms) + 1):
        if i == len(ms) or any(ms[i][k] != ms[start][k] for k in EPISODE_KEYS):
            runs.append((start, i))
            start = i
    a, b = max(runs, key=lambda r: r[1] - r[0])
    assert b - a >= 3, f"no 3 updates in a row rolled out the same episodes: {runs}"
    run = v[a:b]
    assert run.min() < (2 / 3) * run[0], (a, b, v.round(4).tolist())
    assert (np.diff(run) < run[0] / 20).all(), (a, b, v.round(4).tolist())
    assert run[1] < run[0], (a, b, v.round(4).tolist())  # the first step goes down


def test_rl_stages_move_the_policy_with_finite_metrics(mind_run):
    # a2c and reinforce: the rollouts' returns are too noisy over a few updates of 4 episodes for any
    # loss to fall reliably (see above); what must hold is that they start from bc's navigator and
    # change it, log finite values, and that their bookkeeping is exact.
    summary = th.summary(mind_run)
    for s in ("a2c", "reinforce"):
        assert summary[s]["params_sha256"] != summary["bc"]["params_sha256"]
        recs = th.metrics(mind_run, s)
        for r in recs:
            for k, v in r.items():
                if k not in ("stage", "step"):
                    assert v is not None and math.isfinite(v), (s, r["step"], k, v)
            # per-episode sums: return = r_p + r_m + r_f
            assert r["return"] == pytest.approx(r["r_p"] + r["r_m"] + r["r_f"], abs=1e-5)
            assert 0 < r["episode_length"] <= 12 and 0 <= r["stop_rate"] <= 1
    # mind's planned reward is on: r_m is the QA model's answer probability gain, small but not 0
    assert any(r["r_m"] != 0.0 for r in th.metrics(mind_run, "a2c"))
    # REINFORCE's baseline: the first update sets it to the mean return of the steps, then b <- 0.9 b + 0.1 mean
    rec = th.metrics(mind_run, "reinforce")
    b = None
    for r in rec:
        m = np.float32(r["mean_return_step"])
        b = m if b is None else np.float32(0.9) * b + np.float32(0.1) * m
        assert r["baseline"] == pytest.approx(float(b), rel=1e-5, abs=1e-6)


def test_bc_curriculum_in_a_run(tiny, mind_run, tmp_path):
    # master_accuracy 0.01, a check every 2 updates: every check masters the level
    cfg = th.run_config("mind", **th.BC_CURRICULUM)
    entry = run_stage("bc", tiny, str(tmp_path / "run"), cfg, steps=6, quiet=True, init_from=mind_run)
    assert _series(tmp_path / "run", "bc", "curriculum_level").tolist() == [5, 10, 10, 15, 15, 20]
    assert _series(tmp_path / "run", "bc", "mastered").tolist() == [0, 1, 0, 1, 0, 1]
    assert entry["curriculum_level"] == 20
    # the fixture's bc (master_accuracy 1.0, one check at its last update) stays at its first level
    assert set(_series(mind_run, "bc", "curriculum_level")) == {float(th.WHOLE_PATHS)}
    assert _series(mind_run, "bc", "mastered").tolist() == [0.0] * th.RUN_STEPS["bc"]
    assert th.summary(mind_run)["bc"]["curriculum_level"] == th.WHOLE_PATHS


def test_a_stage_trained_on_a_schedule_hands_its_parameters_on(tiny, mind_run, tmp_path):
    """A bc trained with the cosine schedule (its optimizer state shaped by it) is read by
    evaluation and by the next stage, whose configs hold the default schedule; started again with
    another budget (which would reshape the schedule of the updates done), it is refused by name."""
    from mindjax.eval.evaluate import load_agent

    run = str(tmp_path / "run")
    cfg = th.run_config("mind", **{"bc.lr_schedule": "cosine"})
    entry = run_stage("bc", tiny, run, cfg, steps=2, quiet=True, init_from=mind_run)
    written = lambda: [open(os.path.join(run, f)).read() for f in ("metrics.jsonl", "config-bc.json")]  # noqa: E731
    before = written()
    with pytest.raises(CheckpointConfigError, match=r"stage\.steps") as err:
        run_stage("bc", tiny, run, cfg, steps=3, quiet=True, init_from=mind_run)
    assert err.value.fields == ["stage.steps"]
    assert written() == before, "the refusal left the run as it was"
    again = run_stage("bc", tiny, run, cfg, steps=2, quiet=True, init_from=mind_run)
    assert again["params_sha256"] == entry["params_sha256"]
    _, params, info = load_agent(run, "bc")
    plain = th.run_config("mind")
    assert plain.stage("bc").lr_schedule == "constant" and info["nav_stage"] == "bc"
    got = load_stage_params([run], "bc", plain, camera_for(plain.agent), ("navigator",))["navigator"]
    before = load_stage_params([mind_run], "bc", plain, camera_for(plain.agent), ("navigator",))["navigator"]
    leaves = lambda t: jax.tree_util.tree_leaves(t)  # noqa: E731
    assert all(np.array_equal(a, b) for a, b in zip(leaves(got), leaves(params["navigator"])))
    assert not all(np.array_equal(a, b) for a, b in zip(leaves(got), leaves(before))), "it trained"


# ----------------------------------------------------------------------------- compiling once

# (the reward switches and pacman's missing planned reward: the experiments' runs,
# tests/test_experiments.py)


@pytest.mark.parametrize("stage", STAGES)
def test_each_update_compiles_once(tiny, ds, mind_run, tmp_path, stage):
    """A few updates of each stage through build_stage and the generic loop (qa validating after
    every update, so the early-stopping record it writes into the state comes back into the next
    update): the jitted update was traced and compiled once, and never again in steady state."""
    from mindjax.train import programs

    extra = {"qa.val_every": 1} if stage == "qa" else {}
    cfg = th.run_config("mind", **extra)
    steps = 4
    with build_stage(stage, tiny, str(tmp_path / "run"), cfg, steps=steps, init_from=mind_run) as built:
        entry = train_stage(built, quiet=True)
    assert entry["final_step"] == steps
    # bc alone trains on the recovery demonstrations too (tests/test_data_dataset.py)
    q = ds["train"].questions
    recovery = np.flatnonzero(np.isin(q["recovers"], np.flatnonzero(ds["train"].selected)))
    held = set(built.batches.loader.indices.tolist())
    if stage == "bc":
        assert len(recovery) and set(recovery.tolist()) <= held
    else:
        assert not set(recovery.tolist()) & held
    update, ctx, scfg = built.update, built.ctx, built.ctx.config
    for part in (update.program, update.prepare):  # (RL stages: the rollout is a program of its own)
        n = part._cache_size() if part is not None else 1
        assert n == 1, f"{stage}: the update was compiled {n} times"
    # the update of every run of this stage and context in the process (a later seed, a resume)
    assert programs.jitted_update(STAGE_DEFS[stage], ctx, tuple(DataParallel().mesh.devices.flat)) is update
    # a run that differs only in the loop's fields (budget, cadence, questions) shares that update
    other = dataclasses.replace(ctx, config=dataclasses.replace(scfg, steps=7, log_every=3, checkpoint_every=2,
                                                                split="val", questions=5))
    assert programs.jitted_update(STAGE_DEFS[stage], other, tuple(DataParallel().mesh.devices.flat)) is update
    if stage in ("a2c", "reinforce"):
        # the reward ablation's variants: their own switches, as inputs of the same program (that
        # the switched-off terms are 0 through it: tests/test_experiments.py)
        ablated = dataclasses.replace(ctx, config=dataclasses.replace(scfg, rewards=scfg.rewards.without("r_p", "r_m")))
        got = programs.jitted_update(STAGE_DEFS[stage], ablated, tuple(DataParallel().mesh.devices.flat))
        assert got.program is update.program and got is not update
        assert not bool(got.inputs["rewards"]["use_progressive"]) and bool(update.inputs["rewards"]["use_progressive"])
        # a2c and reinforce roll out with one program (their RL fields agree), and learn with their own
        twin = "reinforce" if stage == "a2c" else "a2c"
        tctx = dataclasses.replace(ctx, config=cfg.stage(twin))
        got = programs.jitted_update(STAGE_DEFS[twin], tctx, tuple(DataParallel().mesh.devices.flat))
        assert got.prepare is update.prepare and got.program is not update.program


def test_curriculum_plateau_advances_a_level_that_stopped_improving():
    cfg = BCStageConfig(curriculum_start=5, curriculum_step=5, master_accuracy=0.9, check_every=1, plateau_checks=2,
                        plateau_delta=0.05)
    step = jax.jit(lambda extra, acc, t: bc._curriculum_step(extra, acc, t, cfg, 200))
    e, log = _extra(5), []
    # checks every update: 0.5 (best), 0.7 (improves), 0.6, 0.66 (above the last, not the best by 0.05)
    # -> 2 stale checks: advance; at the new level the best starts afresh: 0.3 improves on nothing yet,
    # 0.4 improves, 0.42, 0.43 -> advance
    for t, acc in enumerate((0.5, 0.7, 0.6, 0.66, 0.3, 0.4, 0.42, 0.43), 1):
        e, mastered, forced, plateau = step(e, jnp.float32(acc), jnp.int32(t))
        assert not bool(mastered) and bool(forced) == bool(plateau)
        log.append((int(e.level), bool(plateau)))
    assert [lv for lv, _ in log] == [5, 5, 5, 10, 10, 10, 10, 15]
    assert [t for t, (_, p) in enumerate(log, 1) if p] == [4, 8]
    # without plateau_checks (the default) nothing but mastery and patience advances
    cfg0 = dataclasses.replace(cfg, plateau_checks=0)
    e = _extra(5)
    for t in range(1, 10):
        e, _, forced = curriculum_update(e, jnp.float32(0.5), jnp.int32(t), cfg0, 200)
        assert not bool(forced)
    assert int(e.level) == 5


def _numpy_returns(rewards, done, gamma):
    """Monte-Carlo discounted returns, a plain loop: G_t = r_t + gamma (1 - done_t) G_{t+1}."""
    g, out = np.zeros(rewards.shape[1]), np.zeros_like(rewards)
    for t in range(rewards.shape[0] - 1, -1, -1):
        g = rewards[t] + gamma * (1.0 - done[t]) * g
        out[t] = g
    return out


def test_rl_policy_gradients_climb_the_numpy_advantage_surrogate(ds, mind_run, tmp_path):
    """On one batch of episodes rolled out by bc's navigator, the gradient each RL stage's loss
    hands the policy (entropy and value terms off) points along the policy-gradient surrogate
    J = mean(A_t log pi(a_t)) whose advantages come from a NumPy loop over the rollout's rewards
    (a2c: G_t - V(s_t), the paper's lambda = 1; reinforce: G_t - b, b = 0 before the first
    update), and a small step along it raises J. A flipped advantage, return or policy-loss sign
    reverses both; a return that ignores the episode ends or the discount bends the gradient."""
    from mindjax.train import a2c, reinforce, rl

    cfg = th.run_config("mind", **{"a2c.entropy_coef": 0.0, "a2c.value_coef": 0.0, "reinforce.entropy_coef": 0.0})
    with build_stage("a2c", ds, str(tmp_path / "a2c"), cfg, init_from=mind_run) as built:
        trained, frozen, ctx = built.state.params, built.frozen, built.ctx
        batch = built.batches.batch_at(0)
    everything = {**frozen, **trained}
    data = jax.jit(lambda p, b, k: rl.prepare(ctx, p, None, b, k))(everything, batch, jax.random.key(3))
    traj = jax.device_get(data.traj)
    mask = np.asarray(traj.active & np.asarray(data.valid)[None], np.float64)
    assert mask.sum() >= 8
    logp_of = jax.jit(lambda p: rl.log_probs(ctx, {**frozen, **p}, data))
    _, _, values, _ = jax.device_get(logp_of(trained))
    returns = _numpy_returns(np.asarray(traj.rewards, np.float64), np.asarray(traj.done, np.float64),
                             float(cfg.a2c.gamma))
    flat = lambda tree: np.concatenate([np.ravel(x) for x in jax.tree.leaves(tree)]).astype(np.float64)  # noqa: E731

    def surrogate(p, adv):
        return jnp.sum(jnp.asarray(adv, jnp.float32) * logp_of(p)[0] * mask) / mask.sum()

    for name, mod, scfg, adv in (("a2c", a2c, cfg.a2c, returns - np.asarray(values, np.float64)),
                                 ("reinforce", reinforce, cfg.reinforce, returns)):
        sctx = dataclasses.replace(ctx, config=scfg)
        extra = reinforce.init_extra(sctx, everything) if mod is reinforce else None
        g_loss = jax.grad(lambda p: mod.loss(sctx, {**frozen, **p}, extra, data, None)[0])(trained)
        g_ref = jax.grad(surrogate)(trained, adv)
        a, b = -flat(g_loss), flat(g_ref)
        assert np.linalg.norm(b) > 0, name
        cos = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
        assert cos > 0.99, (name, cos)
        step = jax.tree.map(lambda x, g: x - 1e-2 * g / np.linalg.norm(a), trained, g_loss)
        before, after = float(surrogate(trained, adv)), float(surrogate(step, adv))
        assert after > before, (name, before, after)
