"""The shipped agents (mindjax.pretrained): each loads, and on the held-out tiny dataset (the test
fixture is the tiny preset of seed 0, the one `eval --pretrained` makes) walks and answers exactly as
the figures shipped with it say, better than the random walker behind the same answerer and than
chance. The suite cannot retrain them; this is the guard that the shipped files and the code agree.
Bad input: an unknown name lists the shipped ones; weights of another config, shape or damaged
bytes are refused, naming what differs.

Cost: an evaluation of every test question (43 x 3 levels) per agent and one of the random walker,
the CLI's eval and one pictured episode: about 3 minutes cold."""

import json
import os
import shutil

import numpy as np
import pytest

from mindjax import load_pretrained
from mindjax.cli import EXIT_REFUSED, main
from mindjax.data import load_dataset
from mindjax.eval.evaluate import evaluate
from mindjax.eval.intervals import episode_arrays, paired_difference
from mindjax.pretrained import REFERENCE_FIELDS, WEIGHTS, available, manifest, reference_of

NAMES = ("mind-small", "pacman-small")


@pytest.fixture(scope="module")
def evaluated(tiny):
    ds = load_dataset(tiny)
    out, walker = {}, None
    for name in NAMES:
        agent, params, info = load_pretrained(name)
        fig = info["figures"]["data"]
        assert (ds.config.preset, int(ds.manifest["seed"])) == (fig["preset"], fig["seed"])
        if walker is None:  # the random walker reads no navigator: behind the shared answerer, once
            walker = evaluate(agent, params, ds, split=fig["split"], driver="random")
        out[name] = (info, evaluate(agent, params, ds, split=fig["split"]), walker)
    assert manifest(NAMES[0])["models"]["qa"] == manifest(NAMES[1])["models"]["qa"]  # the answerer is shared
    assert manifest(NAMES[0])["models"]["perception"] == manifest(NAMES[1])["models"]["perception"]
    return out


def test_a_shipped_house_is_the_one_the_code_generates(tiny):
    """The suite's `tiny` fixture is the shipped copy (tests/conftest.py), so one of its held-out
    houses is generated again here: the same scene, and each shipped question of it among the
    generated ones, in order, with the same expert path (the dataset keeps the balanced subset).
    The whole dataset, byte for byte: the --slow test below."""
    from mindjax.data import preset
    from mindjax.data.generate import process_house
    from mindjax.pretrained import SHIPPED_DATA, tiny_dataset

    assert tiny_dataset() == SHIPPED_DATA  # so eval --pretrained waits for no generation
    sp = load_dataset(tiny)["test"]
    local = int(np.argmax(np.bincount(sp.questions["house"])))  # the house with the most questions
    index = int(sp.house_seed[local])  # seed 0: a house's seed is its index
    made = process_house(preset("tiny"), 0, index)
    for f, arr in made["scene"].items():
        np.testing.assert_array_equal(np.asarray(arr), sp.scenes[f][local], err_msg=f)
    fields = ("actions", "n_actions", "start_pose", "target_pose", "expert_poses", "final_pose")
    key = lambda text, arrays, i: (text, *(np.asarray(arrays[f][i]).tobytes() for f in fields))
    generated = [key(t, made["questions"], i) for i, t in enumerate(made["questions"]["text"])]
    rows = np.flatnonzero(sp.questions["house"] == local)
    shipped = [key(sp.text[i], sp.questions, i) for i in rows]
    assert len(shipped) >= 5
    at = [generated.index(k) if k in generated else -1 for k in shipped]
    assert -1 not in at, [sp.text[i] for i, a in zip(rows, at) if a < 0]
    assert at == sorted(at)


@pytest.mark.slow  # the tiny preset generated in full: about 100 s with a cold compilation cache, 31 s warm
def test_the_shipped_dataset_is_the_one_the_code_generates(tmp_path):
    from mindjax.data import preset
    from mindjax.data.generate import generate
    from mindjax.pretrained import SHIPPED_DATA

    made = generate(str(tmp_path / "tiny"), preset("tiny"), seed=0, workers=2, progress=False)
    with open(os.path.join(SHIPPED_DATA, "manifest.json")) as f:
        shipped = json.load(f)
    assert shipped["files"] == made["files"] and shipped["config"] == made["config"] and shipped["seed"] == made["seed"]


def test_the_shipped_agents_are_listed_and_an_unknown_name_lists_them(capsys):
    assert set(NAMES) <= set(available())
    with pytest.raises(ValueError, match="available: .*mind-small.*pacman-small"):
        load_pretrained("mind-large")
    assert main(["eval", "--pretrained", "mind-large"]) == EXIT_REFUSED
    assert "mind-small" in capsys.readouterr().err


@pytest.mark.parametrize("name", NAMES)
def test_a_shipped_agent_does_what_its_figures_say(evaluated, name):
    info, res, rnd = evaluated[name]
    ref = manifest(name)["reference"]
    got = reference_of(res)
    for k in ("question", "level", "valid", "success", "accuracy", "episode_length"):
        np.testing.assert_array_equal(got[k], ref[k], err_msg=k)
    np.testing.assert_allclose(got["d_T"], ref["d_T"], atol=1e-3)
    assert set(REFERENCE_FIELDS) == set(ref)
    # better than chance and than the random walker behind the same answerer, on these houses
    agent, walker = res["aggregate"]["all"], rnd["aggregate"]["all"]
    shipped = info["figures"]
    for k in ("d_T", "accuracy", "success"):  # the aggregates are the shipped ones too
        assert agent[k] == pytest.approx(shipped["agent"]["all"][k], abs=1e-4), k
        assert walker[k] == pytest.approx(shipped["random_walker"]["all"][k], abs=1e-4), k
    chance = info["figures"]["agent"]["chance"]
    assert agent["accuracy"] > chance + 0.05, (agent["accuracy"], chance)
    assert agent["d_T"] < walker["d_T"], (agent["d_T"], walker["d_T"])
    assert agent["accuracy"] > walker["accuracy"], (agent["accuracy"], walker["accuracy"])


def test_the_shipped_pacman_walks_closer_than_the_random_walker_beyond_its_noise(evaluated):
    """Closed loop, on houses it never trained on: PACMAN after REINFORCE ends nearer the target than
    the random walker behind the same answerer, with the 95% interval of the paired difference in
    d_T (a bootstrap over the questions) below zero: measured -0.42 m [-0.71, -0.10]. (mind-small
    ties the walker on these 43 questions; the fixture run's navigators, 200 bc updates on the tiny
    preset, tie it too: docs/log.md.) A navigator that ignored what it sees, or a walk scored
    against the wrong target, would not."""
    info, res, rnd = evaluated["pacman-small"]
    d = paired_difference([episode_arrays(res)], [episode_arrays(rnd)], "d_T", higher_is_better=False,
                          names=("pacman-small", "random"))
    assert d["a"]["n"] == d["b"]["n"] > 100
    assert d["interval"][1] < 0, d


def test_eval_and_viz_of_a_shipped_agent(tiny, tmp_path):
    out = tmp_path / "ev"
    assert main(["eval", "--pretrained", "mind-small", "--data", tiny, "--limit", "4", "--out", str(out),
                 "--quiet"]) == 0
    (jf,) = [f for f in os.listdir(out / "eval") if f.endswith(".json")]
    with open(out / "eval" / jf) as f:
        r = json.load(f)
    assert r["pretrained"] == "mind-small" and r["nav_stage"] == "a2c" and r["run"] is None
    ds = load_dataset(tiny)
    q = int(np.flatnonzero(ds["test"].questions["spawn_valid"][:, 0])[0])
    pics = tmp_path / "pics"
    assert main(["viz", "episode", "--pretrained", "mind-small", "--data", tiny, "--question", str(q),
                 "--max-actions", "20", "--out", str(pics)]) == 0
    assert {f"mental_images_q{q}.png", f"episode_q{q}.gif", f"topdown_q{q}.png"} <= set(os.listdir(pics))


def _copy(tmp_path):
    d = tmp_path / "weights"
    shutil.copytree(WEIGHTS, d)
    return str(d)


def _edit(weights, name, fn):
    path = os.path.join(weights, f"{name}.json")
    with open(path) as f:
        m = json.load(f)
    fn(m)
    with open(path, "w") as f:
        json.dump(m, f)


def test_weights_that_do_not_fit_the_code_are_refused_naming_what(tmp_path):
    w = _copy(tmp_path)
    _edit(w, "pacman-small", lambda m: m["agent"]["navigator"].update(retired_field=3))
    with pytest.raises(ValueError, match=r"agent\.navigator\.retired_field"):
        load_pretrained("pacman-small", weights=w)
    w = _copy(tmp_path / "b")
    _edit(w, "pacman-small", lambda m: m["agent"]["navigator"].update(hidden=33))
    with pytest.raises(ValueError, match=r"parameter navigator\['\w+'\]\['\w+'\] is float32\(.+\) in the weights "
                                         r"but float32\(.+\) in this code's model"):
        load_pretrained("pacman-small", weights=w)
    w = _copy(tmp_path / "c")
    file = os.path.join(w, manifest("pacman-small")["models"]["navigator"])
    with open(file, "r+b") as f:
        f.truncate(100)
    with pytest.raises(ValueError, match="damaged"):
        load_pretrained("pacman-small", weights=w)
