"""The agent as the product runs it: `Agent.act` stepped in one jitted scan is what the losses
replay. `Agent.replay` on a sampled rollout reproduces the planner and controller logits and the
values the rollout saw at every step, and the MIND input that bc builds from an expert path
(`bc.prepare`) is the imagery state `Agent.act` reads when the expert drives it."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mindjax.data import load_dataset
from mindjax.train import bc
from mindjax.train.agent import Agent, AgentConfig
from mindjax.train.bc import BCStageConfig
from mindjax.train.batches import BatchSampler
from mindjax.train.stage import StageContext, render_poses
from mindjax.sim import CameraConfig

import train_helpers as th
from model_helpers import expert_plan_reference

T, B = 12, 3


def _act_scan(agent, greedy=False):
    """Agent.act over frames (T, B, S, S, 3), the actions its policy samples (or `forced` (T, B))."""

    @jax.jit
    def run(params, key, rgb, q, forced=None):
        def body(carry, x):
            k, frame, a = x
            carry, out = agent.act(params, k, carry, frame, q, greedy=greedy, action=a)
            p = out.policy
            return carry, dict(features=out.features, minds=out.mind, codes=out.code, actions=out.action,
                               planned=p.planned, forced=p.forced, planner_logits=p.planner_logits,
                               controller_logits=p.controller_logits, values=p.value,
                               planner_log_prob=p.planner_log_prob, controller_log_prob=p.controller_log_prob)

        xs = (jax.random.split(key, rgb.shape[0]), rgb, forced)
        return jax.lax.scan(body, agent.initial_carry(rgb.shape[1:2]), xs)[1]

    return run


@pytest.fixture(scope="module")
def mind_agent():
    agent = Agent(AgentConfig.create("mind", size="small", vocab_size=20, num_answers=7, max_len=6))
    params = agent.init(jax.random.key(0))
    # a planner that stops rarely, so that episodes have long runs the controller continues
    pol = params["navigator"]["policy"]
    params["navigator"]["policy"] = dict(pol, bias=pol["bias"].at[3].add(-3.0))
    tokens = jax.random.randint(jax.random.key(1), (B, 6), 1, 20)
    q = agent.encode_question(params, tokens, jnp.ones((B, 6), bool))
    return agent, params, q


def test_replay_reproduces_a_sampled_rollout(mind_agent):
    agent, params, q = mind_agent
    rgb = jax.random.uniform(jax.random.key(2), (T, B, 64, 64, 3))
    rec = jax.device_get(_act_scan(agent)(params, jax.random.key(3), rgb, q))
    planned = np.asarray(rec["planned"])
    # the rollout has both kinds of step, and the controller chose at some of them
    assert planned.any() and (~planned).any() and (~np.asarray(rec["forced"])).any()
    rep = agent.replay(params["navigator"], q, rec["features"], rec["minds"], rec["actions"], rec["planned"])
    tol = dict(rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(rep.planner_logits, rec["planner_logits"], **tol)
    np.testing.assert_allclose(rep.controller_logits, rec["controller_logits"], **tol)
    np.testing.assert_allclose(rep.value, rec["values"], **tol)
    # the log-probs the a2c and reinforce losses take are the rollout's own, at every step
    np.testing.assert_allclose(rep.planner_log_prob, rec["planner_log_prob"], **tol)
    np.testing.assert_allclose(rep.controller_log_prob, rec["controller_log_prob"], **tol)
    np.testing.assert_array_equal(rep.planned, planned)
    np.testing.assert_array_equal(rep.forced, rec["forced"])
    assert (np.asarray(rec["controller_log_prob"]) != 0).any()
    # the planner read the imagery state after (m_0, a_0) .. (m_{t-1}, a_{t-1}): what bc recomputes
    minds = agent.imagery_states(params, rec["codes"], rec["actions"])
    np.testing.assert_allclose(minds, rec["minds"], **tol)
    assert np.abs(rec["minds"][1:]).max() > 0


def test_planned_reward_after_the_rollout_is_the_per_step_one(mind_agent):
    """r_m computed after a rollout at its planner steps only, in chunks (`rollout_planned_rewards`), equals
    the per-step definition on the agent's own carry: at step t, the QA answer on the carry's last 4
    frames plus the mental image of the imagined code, minus that on its last 5 frames. The answerer's
    buffer rebuilt from the recorded features (`recent_frames`) is the carry's at every step."""
    from mindjax.train.episodes import rollout_planned_rewards, recent_frames
    from mindjax.train.rewards import planned_reward

    agent, params, q = mind_agent
    # an answerer that reads the frames strongly, so that the mental image moves its answer
    qa = params["qa"]
    params = {**params, "qa": {**qa, "image_proj": jax.tree_util.tree_map(lambda w: 30.0 * w, qa["image_proj"]),
                               "classifier_out": jax.tree_util.tree_map(lambda w: 30.0 * w, qa["classifier_out"])}}
    tokens = jax.random.randint(jax.random.key(11), (B, 6), 1, 20)
    tmask = jnp.ones((B, 6), bool).at[0, 4:].set(False)
    answer = jnp.array([0, 3, 6])
    rgb = jax.random.uniform(jax.random.key(12), (T, B, 64, 64, 3))

    @jax.jit
    def per_step(params, key):
        def body(carry, x):
            k, frame = x
            carry, out = agent.act(params, k, carry, frame, q)
            logits = agent.answer(params, carry, tokens, tmask)
            with_m = agent.answer_with_mental_image(params, carry.frames, carry.frame_mask, out.imagined, tokens, tmask)
            return carry, dict(features=out.features, imagined=out.imagined, planned=out.policy.planned,
                               logits=logits, r_m=planned_reward(with_m, logits, answer))

        return jax.lax.scan(body, agent.initial_carry((B,)), (jax.random.split(key, T), rgb))[1]

    rec = jax.device_get(per_step(params, jax.random.key(13)))
    # the steps of running episodes: cut some episodes short, so the count is no multiple of B
    where = np.asarray(rec["planned"]) & (np.arange(T)[:, None] < np.array([T, 7, 4])[None])
    assert 2 * B < where.sum() < where.size and where.sum() % B and (~where).any()
    got = jax.device_get(jax.jit(rollout_planned_rewards, static_argnums=0)(
        agent, params, rec["features"], rec["imagined"], where, tokens, tmask, answer))
    want = np.where(where, rec["r_m"], 0.0)
    assert np.abs(want).max() > 1e-2  # the mental image moves the answer
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)
    t, b = np.meshgrid(np.arange(T), np.arange(B), indexing="ij")
    frames, fmask = recent_frames(rec["features"], t.reshape(-1), b.reshape(-1), agent.config.qa.num_frames)
    logits = agent.qa.answer(params["qa"], frames, fmask, tokens[b.reshape(-1)], tmask[b.reshape(-1)])
    np.testing.assert_allclose(np.asarray(logits).reshape(rec["logits"].shape), rec["logits"], rtol=1e-4, atol=1e-5)


def test_an_expert_drives_act_and_replay_by_one_rule(mind_agent):
    """Actions handed to Agent.act (an expert driving the agent) and the same actions replayed with
    no recorded planner steps (behaviour cloning) take the one teacher-forced policy step: the
    planner chooses where a plain-Python rule says, and logits, values and log-probs agree."""
    agent, params, q = mind_agent
    actions = np.array([[0] * 7 + [1, 1, 3, 2, 2],     # 5 repeats then forced; a change; stop; after the stop
                        [1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 3, 3],
                        [2, 0, 2, 0, 0, 3, 0, 0, 0, 0, 0, 0]]).T.astype(np.int32)
    assert actions.shape == (T, B)
    rgb = jax.random.uniform(jax.random.key(7), (T, B, 64, 64, 3))
    rec = jax.device_get(_act_scan(agent)(params, jax.random.key(8), rgb, q, jnp.asarray(actions)))
    np.testing.assert_array_equal(rec["actions"], actions)
    plan, forced = expert_plan_reference(actions, agent.config.navigator.max_repeats)
    np.testing.assert_array_equal(rec["planned"], plan)
    np.testing.assert_array_equal(rec["forced"], forced)
    rep = jax.device_get(agent.replay(params["navigator"], q, rec["features"], rec["minds"], jnp.asarray(actions)))
    np.testing.assert_array_equal(rep.planned, plan)
    tol = dict(rtol=1e-5, atol=1e-5)
    for got, want in ((rep.planner_logits, "planner_logits"), (rep.controller_logits, "controller_logits"),
                      (rep.value, "values"), (rep.planner_log_prob, "planner_log_prob"),
                      (rep.controller_log_prob, "controller_log_prob")):
        np.testing.assert_allclose(got, rec[want], **tol)


def _planner_stepped(cfg):
    return dataclasses.replace(cfg, imagery=dataclasses.replace(cfg.imagery, stepping="planner"))


def test_planner_stepped_imagery_moves_on_at_the_planner_steps_only(mind_agent):
    """With imagery.stepping="planner" (the paper's), a sampled rollout's planner reads an imagery
    state that the controller's repeats leave as it was, and that is the state after the (m_t, a_t)
    of the planner steps before it: what `imagery_states` rebuilds from the rollout's planner steps."""
    agent, params, q = mind_agent
    agent = Agent(_planner_stepped(agent.config))
    rgb = jax.random.uniform(jax.random.key(12), (T, B, 64, 64, 3))
    rec = jax.device_get(_act_scan(agent)(params, jax.random.key(13), rgb, q))
    planned, minds = np.asarray(rec["planned"]), np.asarray(rec["minds"])
    assert planned.any() and (~planned[1:]).any()
    held = ~planned[:-1]  # after a step the planner did not take, the next step reads the same state
    np.testing.assert_array_equal(minds[1:][held], minds[:-1][held])
    assert np.abs(minds[1:][planned[:-1]] - minds[:-1][planned[:-1]]).max() > 1e-4
    tol = dict(rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(agent.imagery_states(params, rec["codes"], rec["actions"], rec["planned"]), minds, **tol)
    # by hand: the imagery model stepped over the planner steps' pairs alone
    for b in range(B):
        c = agent.imagery.initial_carry(())
        for t in range(T):
            np.testing.assert_allclose(minds[t, b], agent.imagery.hidden(c), **tol)
            if planned[t, b]:
                c, _ = agent.imagery.step(params["imagery"], c, rec["codes"][t, b], rec["actions"][t, b])


@pytest.mark.parametrize("stepping", ["action", "planner"])
def test_bc_inputs_are_what_the_agent_reads_behind_the_expert(tiny, mind_agent, stepping):
    """bc.prepare on a whole expert path (level and window beyond its length: the window starts at
    the path's first action) gives the features and MIND states Agent.act computes from the frames
    at the path's poses when the expert's actions drive it (with either imagery stepping)."""
    ds = load_dataset(tiny)
    cfg = th.run_config("mind").agent
    agent = Agent(_planner_stepped(cfg) if stepping == "planner" else cfg)
    params = agent.init(jax.random.key(4))
    batch = BatchSampler(ds, 2, 0).batch_at(0)
    L = int(ds.config.max_actions)
    cfg = dataclasses.replace(BCStageConfig(), window=L, spawn="level", cache=False)
    ctx = StageContext(agent, cfg, CameraConfig(width=64, height=64), path_length=L)
    extra = bc.init_extra(ctx, params)._replace(level=jnp.int32(10 * L))
    data = jax.jit(lambda p, b: bc.prepare(ctx, p, extra, b, jax.random.key(5)))(params, batch)
    b = batch.questions
    rgb = jnp.swapaxes(render_poses(b.scene, b.poses[:, :L], ctx.camera).rgb, 0, 1)
    q = agent.encode_question(params, b.tokens, b.token_mask)
    actions = jnp.swapaxes(b.actions[:, :L], 0, 1).astype(jnp.int32)
    rec = jax.device_get(_act_scan(agent)(params, jax.random.key(6), rgb, q, actions))
    mask = np.asarray(data.mask)
    assert mask.sum(0).min() > 3
    np.testing.assert_array_equal(np.asarray(data.actions)[mask], np.asarray(rec["actions"])[mask])
    # The two paths render the same poses in differently shaped programs: on some hosts a pixel on
    # a box edge comes out another colour in one of them, which moves that frame's features by
    # ~1e-3 (and the imagery states after it a little). A misaligned step moves every row by far more.
    _rows_agree(np.asarray(data.feats)[mask], rec["features"][mask], exact_share=0.98)
    _rows_agree(np.asarray(data.minds)[mask], rec["minds"][mask], exact_share=0.9)
    assert np.abs(np.asarray(data.minds)[mask]).max() > 0


def _rows_agree(got, want, exact_share, atol=5e-3):
    """Every row within `atol`, and at least `exact_share` of the rows equal to float tolerance."""
    exact = np.all(np.isclose(got, want, rtol=1e-5, atol=1e-5), axis=-1)
    assert exact.mean() >= exact_share, f"only {exact.sum()} of {exact.size} rows agree"
    np.testing.assert_allclose(got, want, rtol=0, atol=atol)


def test_planner_stepped_imagery_trains_on_the_next_planner_steps_code(tiny):
    """imagery.prepare with stepping="planner": each window steps at the planner steps of its
    expert actions carried out from the window's start (the rule in words, NumPy), and the target of
    each such step but the stop is the VAE code at the next one, read from frames rendered by hand."""
    from mindjax.train import imagery

    ds = load_dataset(tiny)
    agent = Agent(_planner_stepped(th.run_config("mind").agent))
    params = agent.init(jax.random.key(14))
    batch = BatchSampler(ds, 4, 0).batch_at(0)
    L = int(ds.config.max_actions)
    cam = CameraConfig(width=64, height=64)
    cfg = dataclasses.replace(th.run_config("mind").imagery, window=12, cache=False)
    ctx = StageContext(agent, cfg, cam, path_length=L)
    d = jax.device_get(jax.jit(lambda p, b, k: imagery.prepare(ctx, p, None, b, k))(params, batch, jax.random.key(15)))
    b = batch.questions
    codes = np.asarray(jax.jit(lambda p, s, x: agent.code(p, render_poses(s, x, cam).rgb))(params, b.scene, b.poses))
    acts, n = np.asarray(b.actions), np.asarray(b.action_mask).sum(1)
    R = agent.config.navigator.max_repeats
    checked = 0
    for j in range(4):
        start = int(np.argmin(np.abs(codes[j] - d.ms[0, j]).sum(-1)))  # where the window starts
        np.testing.assert_allclose(d.ms[:, j], codes[j, np.minimum(start + np.arange(12), L)], atol=1e-4)
        seq = acts[j, start:n[j]]
        plan = expert_plan_reference(seq[:, None], R)[0][:, 0]
        want_steps = np.zeros(12, bool)
        want_steps[:min(12, len(seq))] = plan[:12]
        np.testing.assert_array_equal(d.steps[:, j], want_steps)
        for t in range(12):
            later = np.flatnonzero(plan[t + 1:]) + t + 1 if t < len(plan) else []
            has = bool(want_steps[t]) and len(later) > 0
            assert bool(d.mask[t, j]) == has, (j, t)
            if has:
                assert later[0] - t <= R
                np.testing.assert_allclose(d.targets[t, j], codes[j, start + later[0]], atol=1e-4)
                checked += 1
    assert checked >= 4


def test_zeroed_imagination_feeds_the_planner_zeros_and_nothing_else_changes(mind_agent):
    """`Agent(cfg, zero_imagination=True)`: the planner reads zeros where it reads h_t, so its logits
    are those of the same navigator given zeros, while the imagery model and the VAE codes step on
    as before; a PACMAN agent, which has no imagination, refuses the option by name."""
    agent, params, q = mind_agent
    zeroed = dataclasses.replace(agent, zero_imagination=True)
    rgb = jax.random.uniform(jax.random.key(2), (T, B, 64, 64, 3))
    forced = jax.random.randint(jax.random.key(4), (T, B), 0, 3)  # the same actions for both
    on = jax.device_get(_act_scan(agent)(params, jax.random.key(3), rgb, q, forced))
    off = jax.device_get(_act_scan(zeroed)(params, jax.random.key(3), rgb, q, forced))
    assert np.abs(on["minds"][1:]).max() > 0 and np.abs(off["minds"]).max() == 0
    np.testing.assert_array_equal(off["codes"], on["codes"])  # the world model still sees every frame
    rep = agent.replay(params["navigator"], q, on["features"], np.zeros_like(on["minds"]), forced, on["planned"])
    np.testing.assert_allclose(off["planner_logits"], rep.planner_logits, rtol=1e-5, atol=1e-5)
    assert np.abs(off["planner_logits"][1:] - on["planner_logits"][1:]).max() > 1e-4
    with pytest.raises(ValueError, match="zero_imagination.*'pacman'"):
        Agent(AgentConfig.create("pacman", size="small", vocab_size=20, num_answers=7, max_len=6), zero_imagination=True)
