"""Questions, vocabularies, balancing and the blindfold baseline (no rendering, no JAX compiles)."""

from collections import Counter

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mindjax.data import (
    ANSWER_VOCAB, QUESTION_TYPES, QUESTION_VOCAB, answer_from_ground_truth, decode, encode, generate_questions,
    preset, tokenize,
)
from mindjax.data.balance import answer_entropy, balance
from mindjax.data.blindfold import blindfold_report
from mindjax.data.generate import sample_questions, split_of_houses, house_seed
from mindjax.data.questions import REL_TEXT
from mindjax.data.vocab import MAX_QUESTION_TOKENS, UNK
from mindjax.scenes import COLOR_NAMES, OBJECT_NAMES, ROOM_TYPES, generate_house


@settings(max_examples=60)
@given(st.integers(0, 10**6))
def test_every_answer_matches_ground_truth(seed):
    house = generate_house(seed)
    qs = generate_questions(house)
    assert len(set((q.type, q.text) for q in qs)) == len(qs), "a question is asked twice"
    kinds_in_house = Counter(o.kind for o in house.objects)
    kinds_in_room = Counter((o.room, o.kind) for o in house.objects)
    for q in qs:
        assert answer_from_ground_truth(house, q.type, q.text) == q.answer, q
        ref = house.objects[q.referent]
        if q.type in ("location", "color"):
            assert kinds_in_house[ref.kind] == 1
            assert q.answer == (house.rooms[ref.room].type if q.type == "location" else ref.color)
        else:
            assert kinds_in_room[(ref.room, ref.kind)] == 1
            assert q.room == ref.room
        if q.type == "color_room":
            assert q.answer == ref.color
        if q.type == "preposition":
            rel = next(r for r, t in REL_TEXT.items() if f" {t} the " in q.text)
            subs = [s for s, r, o in house.relations if r == rel and o == q.referent]
            assert subs == [q.subject] and house.objects[q.subject].kind == q.answer
        assert q.answer in ANSWER_VOCAB
        assert all(t in QUESTION_VOCAB for t in tokenize(q.text))


def test_ambiguous_questions_are_left_out():
    # over many houses, kinds that occur twice in a house never get a location/color question
    asked = 0
    for seed in range(40):
        house = generate_house(seed)
        twice = {k for k, n in Counter(o.kind for o in house.objects).items() if n > 1}
        for q in generate_questions(house):
            if q.type in ("location", "color"):
                assert house.objects[q.referent].kind not in twice
                asked += 1
    assert asked > 100


def test_all_four_types_are_asked():
    c = Counter(q.type for s in range(20) for q in generate_questions(generate_house(s)))
    assert set(c) == set(QUESTION_TYPES) and min(c.values()) >= 20


def test_vocabularies_and_tokenizer():
    assert QUESTION_VOCAB.tokens[0] == "<pad>"
    assert set(ROOM_TYPES) | set(COLOR_NAMES) | set(OBJECT_NAMES) == set(ANSWER_VOCAB.tokens)
    ids = encode("what is next to the tv stand in the living room?")
    assert ids.shape == (MAX_QUESTION_TOKENS,) and ids.dtype == np.int32
    assert decode(ids) == "what is next to the tv stand in the living room?"
    assert QUESTION_VOCAB.id("zebra") == QUESTION_VOCAB.id(UNK)
    with pytest.raises(ValueError, match="tokens"):
        encode("what " * 20)


def test_balance_makes_answers_uniform_within_each_text():
    texts = ["q1"] * 10 + ["q2"] * 4 + ["q3"] * 3
    answers = ["a"] * 7 + ["b"] * 3 + ["a", "b", "c", "c"] + ["a"] * 3
    keep = balance(texts, answers, ["location"] * len(texts), seed=0, min_answers=2)
    kept = Counter((t, a) for t, a, k in zip(texts, answers, keep) if k)
    assert kept == {("q1", "a"): 3, ("q1", "b"): 3, ("q2", "a"): 1, ("q2", "b"): 1, ("q2", "c"): 1}
    assert np.array_equal(keep, balance(texts, answers, ["location"] * len(texts), seed=0, min_answers=2))
    assert balance(texts, answers, ["color"] * len(texts), seed=0, min_answers=2, only_types=("location",)).all()
    e = answer_entropy(["a", "b", "a", "b"])
    assert e["normalized"] == 1.0 and e["n_answers"] == 2


def test_blindfold_learns_a_give_away():
    # answers fully determined by the question: the classifier must find them
    rng = np.random.default_rng(0)
    kinds = [k for k in OBJECT_NAMES[:8]]
    room = {k: ROOM_TYPES[i % 5] for i, k in enumerate(kinds)}
    ks = rng.choice(kinds, 400)
    texts = [f"what room is the {k.replace('_', ' ')} located in?" for k in ks]
    tokens = np.stack([encode(t) for t in texts])
    ans = np.array([ANSWER_VOCAB.id(room[k]) for k in ks])
    splits = np.array(["train"] * 300 + ["test"] * 100)
    r = blindfold_report(tokens, ans, np.zeros(400, int), splits, ("location",))
    assert r["location"]["test"] == 1.0 and r["location"]["k"] == 5


@pytest.mark.slow
def test_balancing_target_on_the_small_preset():
    """With balancing on, blindfold test accuracy <= 1/k + 0.10 per type, over the small preset's
    question pool (its houses, splits and per-house draws; the viewpoint and expert filters, which
    drop a few percent of the questions, are left out here to keep the test fast)."""
    cfg = preset("small")
    split = split_of_houses(cfg, 0)
    T, A, Y, S = [], [], [], []
    for i in range(cfg.n_houses):
        rng = np.random.default_rng([0, 2, i])
        for q in sample_questions(generate_house(house_seed(0, i), cfg.house_config), cfg, rng):
            T.append(q.text), A.append(q.answer), Y.append(q.type), S.append(split[i])
    keep = balance(T, A, Y, seed=3, min_answers=cfg.min_answers, only_types=cfg.balance_types)
    tok = np.stack([encode(t) for t in T])
    ans = np.array([ANSWER_VOCAB.id(a) for a in A])
    ty = np.array([QUESTION_TYPES.index(y) for y in Y])
    S = np.array(S)
    on = blindfold_report(tok[keep], ans[keep], ty[keep], S[keep], QUESTION_TYPES)
    off = blindfold_report(tok, ans, ty, S, QUESTION_TYPES)
    for t in QUESTION_TYPES:
        assert on[t]["n_test"] >= 20, (t, on[t])
        assert on[t]["test"] <= on[t]["chance"] + 0.10, (t, on[t])
    # without balancing, the location questions give their answer away (the room-type prior)
    assert off["location"]["test"] > off["location"]["chance"] + 0.10


def test_config_validation_names_the_field():
    from mindjax.data import DataConfig

    with pytest.raises(ValueError, match="DataConfig.n_houses"):
        DataConfig(n_houses=0)
    with pytest.raises(ValueError, match="DataConfig.split_fractions"):
        DataConfig(split_fractions=(0.5, 0.5, 0.5))
    with pytest.raises(ValueError, match="DataConfig.target_visible"):
        DataConfig(min_visible=0.05, target_visible=0.02)
    with pytest.raises(ValueError, match="unknown preset"):
        preset("huge")
    cfg = preset("small", balance=False)
    assert DataConfig.from_json(cfg.to_json()) == cfg


def test_splits_are_by_house():
    cfg = preset("paper")
    split = split_of_houses(cfg, 0)
    c = Counter(split.tolist())
    assert c["train"] + c["val"] + c["test"] == 770 and c["val"] == 77 and c["test"] == 85
    assert np.array_equal(split, split_of_houses(cfg, 0)) and not np.array_equal(split, split_of_houses(cfg, 1))
