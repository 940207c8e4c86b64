"""The evaluation loop: the expert navigator (d_T near 0, stop 100%, QA accuracy equal to the QA
model's on the expert's final frames) and a random navigator (the `mindjax eval` command:
tests/test_eval_cli.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mindjax.data import load_dataset
from mindjax.data.loader import Loader
from mindjax.eval.evaluate import evaluate, evaluate_batch, evaluated_questions
from mindjax.eval.metrics import METRIC_NAMES
from mindjax.sim.camera import CameraConfig
from mindjax.sim.env import EnvConfig, EQAEnv
from mindjax.train import qa as qa_stage
from mindjax.train.agent import Agent
from mindjax.train.config import load_config
from mindjax.train.stage import StageBatch, StageContext

N_QUESTIONS = 16


@pytest.fixture(scope="module")
def setup(tiny):
    ds = load_dataset(tiny)
    cfg = load_config("mind", size="small")
    agent = Agent(cfg.agent)
    params = agent.init(jax.random.key(3))
    return ds, cfg, agent, params


@pytest.fixture(scope="module")
def expert_result(setup):
    ds, _, agent, params = setup
    return evaluate(agent, params, ds, "test", max_actions=40, batch_size=8, driver="expert", levels=(0,),
                    limit=N_QUESTIONS)


def test_expert_reaches_the_target_and_stops(setup, expert_result):
    agg = expert_result["aggregate"]["T-10"]
    assert agg["n"] + agg["n_invalid"] == N_QUESTIONS
    assert agg["stop"] == 1.0
    assert agg["d_delta"] > 0
    # every episode ends on the target viewpoint: within the distance grid's resolution (its cells
    # are 0.1 m: d_T up to 0.099 m is measured here), under half a forward step, so that an expert
    # stopping one forward short (0.25 m) fails; and at T-10 it needs its 10 actions and the stop
    ends = [e for e in expert_result["episodes"] if e["valid"]]
    assert max(e["d_T"] for e in ends) < 0.125, sorted(e["d_T"] for e in ends)[-3:]
    assert min(e["episode_length"] for e in ends) >= 11
    assert all(e["success"] == 1.0 and e["spl"] > 0 for e in ends)
    # the expert ends at the target viewpoint: in the question's room where that viewpoint is (some
    # datasets' viewpoints lie just past a doorway, in the next room: r_T is then 0 for the oracle too)
    q, sc = setup[0]["test"].questions, setup[0]["test"].scenes
    for e in expert_result["episodes"]:
        if e["valid"]:
            assert e["d_min"] <= e["d_T"] + 1e-6 and e["d_min"] <= e["d_0"] + 1e-6
            assert 1 <= e["rank"] and 0 < e["reciprocal_rank"] <= 1
            x0, y0, x1, y1 = sc["room_rect"][q["house"][e["question"]], q["room"][e["question"]]]
            x, y = q["target_pose"][e["question"], :2]
            margin = min(x - x0, x1 - x, y - y0, y1 - y)  # > 0 inside the room, < 0 outside
            if abs(margin) > 0.15:
                assert e["r_T"] == float(margin > 0), (e, margin)
            assert e["r_e"] >= e["r_T"]


def test_expert_accuracy_equals_qa_on_expert_final_frames(setup, expert_result):
    """Driven by the dataset's expert from T-10, the agent ends the dataset's expert path, so its
    answer (QA called once, on the frames it saw) is the QA model's on the path's last 5 frames:
    the logits agree, not just the argmax (an untrained QA model would give one answer anyway)."""
    ds, cfg, agent, params = setup
    loader = Loader(ds, "test", N_QUESTIONS)
    batch = loader.batch(evaluated_questions(loader.indices, N_QUESTIONS))
    ctx = StageContext(agent, cfg.qa, CameraConfig(width=64, height=64))
    data = jax.jit(lambda p, b: qa_stage.prepare(ctx, p, None, StageBatch(b), jax.random.key(0)))(params, batch)
    answer = jax.jit(agent.qa.answer)  # (jitted: one program, not op by op)
    direct = answer(params["qa"], data.feats, data.mask, data.tokens, data.token_mask)
    # evaluate_batch as `evaluate` calls it for expert_result (its batches of 8: its compiled program)
    s = agent.config.image_size
    env = EQAEnv(EnvConfig(camera=CameraConfig(width=s, height=s), max_actions=40))
    rooms = jnp.asarray(ds["test"].questions["room"])
    outs = [evaluate_batch(agent, env, params, jax.random.key(0), loader.batch(idx), rooms[idx],
                           jnp.zeros((8,), jnp.int32), driver="expert")
            for idx in np.split(np.asarray(evaluated_questions(loader.indices, N_QUESTIONS), np.int32), N_QUESTIONS // 8)]
    valid = np.concatenate([np.asarray(o["valid"]) for o in outs])
    assert valid.sum() >= N_QUESTIONS - 1
    got = np.concatenate([np.asarray(o["logits"]) for o in outs])
    np.testing.assert_allclose(got[valid], np.asarray(direct)[valid], rtol=1e-5, atol=1e-6)
    # the logits depend on the frames: the same questions with frames shuffled across them answer otherwise
    perm = np.roll(np.arange(N_QUESTIONS), 1)
    shuffled = answer(params["qa"], data.feats[perm], data.mask[perm], data.tokens, data.token_mask)
    assert np.abs(np.asarray(shuffled) - np.asarray(direct))[valid & valid[perm]].max(axis=-1).min() > 1e-5
    acc = np.array([e["accuracy"] for e in expert_result["episodes"]])
    evalid = np.array([e["valid"] for e in expert_result["episodes"]])
    np.testing.assert_array_equal(acc[evalid], (np.argmax(direct, -1) == np.asarray(batch.answer))[evalid])


def test_random_navigator(setup):
    ds, _, agent, params = setup
    # the expert's budget and batch (expert_result): the scripted drivers share that compiled program
    res = evaluate(agent, params, ds, "test", max_actions=40, batch_size=8, driver="random", levels=(0, 2), limit=8)
    assert set(res["aggregate"]) == {"T-10", "T-30", "T-50", "all"}
    assert res["aggregate"]["T-30"]["n"] == 0
    for e in res["episodes"]:
        assert all(np.isfinite(e[k]) for k in METRIC_NAMES)
        assert e["episode_length"] <= 40
        if e["valid"]:  # (an invalid episode, its spawn missing, is never started: its values are zeros)
            assert (e["stop"] == 1.0) == (e["episode_length"] < 40) or e["stop"] == 1.0


def test_a_limited_evaluation_spreads_its_questions_over_the_split(setup):
    """`limit` questions evenly spaced over the split, so over its houses (stored one after the
    other), not the first `limit`: the first and the last question, distinct and in order."""
    ds = setup[0]
    idx = Loader(ds, "test", 1).indices
    houses = ds["test"].questions["house"]
    for k in (2, 3, len(idx) // 2):
        got = evaluated_questions(idx, k)
        assert len(got) == k and len(set(got.tolist())) == k and np.all(np.diff(got) > 0)
        assert got[0] == idx[0] and got[-1] == idx[-1] and set(got) <= set(idx)
    assert set(houses[evaluated_questions(idx, len(set(houses[idx])) * 3)]) == set(houses[idx])
    np.testing.assert_array_equal(evaluated_questions(idx, None), idx)
    np.testing.assert_array_equal(evaluated_questions(idx, len(idx) + 5), idx)
    with pytest.raises(ValueError, match="limit"):
        evaluated_questions(idx, 0)


def test_an_experiments_cached_evaluation_is_of_the_questions_it_names(tmp_path, tiny, mind_run, monkeypatch):
    """`Experiment.evaluate` reuses its cached aggregate only for the same questions (and actions
    and seed): a budget that evaluates other questions evaluates again, never reads the old file."""
    import dataclasses

    import mindjax.eval.evaluate as ev
    from mindjax.experiments.common import Experiment, budget

    calls = []
    real = ev.evaluate
    monkeypatch.setattr(ev, "evaluate", lambda *a, **k: calls.append(k["limit"]) or real(*a, **k))
    smoke = budget("smoke")
    first = Experiment(str(tmp_path / "exp"), smoke, data=tiny, quiet=True, pretrain=mind_run)
    agg = first.evaluate("pretrain", driver="random")
    assert first.evaluate("pretrain", driver="random") == agg and calls == [smoke.eval_limit]
    other = dataclasses.replace(smoke, eval_limit=smoke.eval_limit - 1)
    again = Experiment(str(tmp_path / "exp"), other, data=tiny, quiet=True, pretrain=mind_run)
    again.evaluate("pretrain", driver="random")
    assert calls == [smoke.eval_limit, smoke.eval_limit - 1]


@pytest.mark.parametrize("driver, heading", [("expert", "expert"), ("expert", "random"), ("agent", "expert")])
def test_the_stream_gives_the_lockstep_metrics(setup, driver, heading):
    """Streamed through 8 slots (each taking the next of 16 episodes a level once its own ends), the
    episodes end as the lockstep batches end them: every metric of every valid episode agrees."""
    ds, _, agent, params = setup
    # the expert evaluation's sizes (expert_result, evaluate_batch above): their compiled programs
    kw = dict(max_actions=40, batch_size=8, driver=driver, limit=N_QUESTIONS, spawn_heading=heading)
    streamed = evaluate(agent, params, ds, "test", stream=True, **kw)
    lockstep = evaluate(agent, params, ds, "test", stream=False, **kw)
    lengths = set()
    for a, b in zip(streamed["episodes"], lockstep["episodes"]):
        assert (a["question"], a["level"], a["valid"]) == (b["question"], b["level"], b["valid"])
        if a["valid"]:
            for m in METRIC_NAMES:
                assert a[m] == pytest.approx(b[m], abs=1e-4), (m, a, b)
            lengths.add(a["episode_length"])
    assert len(lengths) > 1 or driver == "agent"  # slots were refilled at different steps
    assert streamed["aggregate"]["all"]["n"] > 2 * 8
