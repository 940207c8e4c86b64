"""The QA model (mindjax.models.qa) and the baselines (mindjax.models.baselines): shapes, masks,
attention weights, the mental image in place of the oldest frame, jit/vmap, gradients; the
blindfold answers from the question alone."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mindjax.models import Blindfold, QAConfig, QAModel, QuestionConfig, blindfold_config, with_mental_image

Q = QuestionConfig(vocab_size=30, max_len=6, embed_dim=8, hidden=12)
CFG = QAConfig(question=Q, image_dim=16, hidden=12, num_answers=7)
TOKENS = jnp.array([[3, 4, 5, 0, 0, 0], [7, 8, 9, 10, 0, 0]], jnp.int32)


@pytest.fixture(scope="module")
def qa():
    model = QAModel(CFG)
    params = model.init(jax.random.key(0))
    feats = jax.random.normal(jax.random.key(1), (2, 5, 16))
    return model, params, feats, jax.jit(model.answer)


def test_default_shapes():
    model = QAModel()
    params = jax.eval_shape(model.init, jax.random.key(0))
    out = jax.eval_shape(model.answer, params, jnp.zeros((2, 5, 128)), jnp.ones((2, 5), bool), TOKENS)
    assert out.shape == (2, 172) and out.dtype == jnp.float32
    assert params["question"]["lstm1"]["hi"]["kernel"].shape == (128, 128)


def test_answer_masks_and_attention(qa):
    model, params, feats, answer = qa
    mask = jnp.array([[True] * 5, [False, False, True, True, True]])
    logits = answer(params, feats, mask, TOKENS)
    assert logits.shape == (2, 7) and bool(jnp.all(jnp.isfinite(logits)))
    # a masked frame does not matter
    changed = feats.at[1, 0].set(100.0)
    np.testing.assert_allclose(answer(params, changed, mask, TOKENS), logits, atol=1e-5)
    att = model.attention(params, feats, mask, TOKENS)
    np.testing.assert_allclose(att.sum(-1), 1.0, rtol=1e-5)
    assert np.all(np.asarray(att)[1, :2] == 0)
    # the attention has no position term: the frame order does not matter
    perm = jnp.array([4, 2, 0, 3, 1])
    np.testing.assert_allclose(answer(params, feats[:, perm], mask[:, perm], TOKENS), logits, atol=1e-5)
    # no frames at all: finite, zero attention
    none = jnp.zeros((2, 5), bool)
    assert bool(jnp.all(jnp.isfinite(answer(params, feats, none, TOKENS))))
    assert float(jnp.abs(model.attention(params, feats, none, TOKENS)).max()) == 0.0
    # vmap over examples = batched call
    lv = jax.vmap(lambda f, m, t: model.answer(params, f, m, t))(feats, mask, TOKENS)
    np.testing.assert_allclose(lv, logits, atol=1e-5)


def test_mental_image_takes_the_oldest_slot(qa):
    model, params, feats, answer = qa
    mask = jnp.ones((2, 5), bool)
    mental = jax.random.normal(jax.random.key(4), (2, 16))
    f2, m2 = with_mental_image(feats, mask, mental)
    np.testing.assert_array_equal(f2[:, :4], feats[:, 1:])
    np.testing.assert_array_equal(f2[:, 4], mental)
    assert bool(jnp.all(m2))
    # P(o* | I^-3..I^0, M_t) differs from P(o* | I^-4..I^0), and the oldest frame no longer matters
    with_m = answer(params, f2, m2, TOKENS)
    assert float(jnp.abs(with_m - answer(params, feats, mask, TOKENS)).max()) > 1e-6
    f3, _ = with_mental_image(feats.at[:, 0].set(50.0), mask, mental)
    np.testing.assert_allclose(answer(params, f3, m2, TOKENS), with_m, atol=1e-5)
    # a partly filled history: the mental image slot is always valid
    _, m4 = with_mental_image(feats, jnp.array([[False] * 5, [False, False, False, True, True]]), mental)
    np.testing.assert_array_equal(m4, [[False, False, False, False, True], [False, False, True, True, True]])


def test_gradients_finite(qa):
    model, params, feats, _ = qa
    labels = jnp.array([1, 5])

    def loss(p, f):
        lp = jax.nn.log_softmax(model.answer(p, f, None, TOKENS))
        return -jnp.mean(jnp.take_along_axis(lp, labels[:, None], -1))

    gp, gf = jax.jit(jax.grad(loss, argnums=(0, 1)))(params, feats)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(gp))
    assert float(jnp.abs(gf).max()) > 0 and float(jnp.abs(gp["question"]["embed"]["embedding"]).max()) > 0


def test_blindfold_is_a_config_switch():
    bf = Blindfold(Q, num_answers=7, hidden=12)
    assert bf.config == blindfold_config(Q, num_answers=7, hidden=12)
    assert bf.config.use_vision is False and bf.config.question.kind == "bow"
    params = bf.init(jax.random.key(0))
    assert "image_proj" not in params and set(params["question"]) == {"embed", "bow"}
    logits = bf.answer(params, None, None, TOKENS)
    assert logits.shape == (2, 7)
    # frames are ignored; padding is ignored (bag of words over the real tokens)
    np.testing.assert_allclose(bf.answer(params, jnp.ones((2, 5, 16)), jnp.ones((2, 5), bool), TOKENS), logits, atol=1e-6)
    longer = jnp.concatenate([TOKENS, jnp.zeros((2, 3), jnp.int32)], -1)
    np.testing.assert_allclose(bf.answer(params, None, None, longer), logits, atol=1e-6)
    # word order does not matter to a bag of words
    np.testing.assert_allclose(bf.answer(params, None, None, jnp.array([[5, 3, 4, 0, 0, 0]])), logits[:1], atol=1e-6)
    g = jax.jit(jax.grad(lambda p: jnp.sum(jax.nn.log_softmax(bf.answer(p, None, None, TOKENS))[:, 2])))(params)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(g))
    assert float(jnp.abs(g["question"]["embed"]["embedding"]).max()) > 0
    with pytest.raises(ValueError, match="use_vision"):
        bf.attention(params, None, None, TOKENS)


def test_qa_input_checks(qa):
    model, params, feats, _ = qa
    with pytest.raises(ValueError, match="QAConfig.num_frames"):
        model.answer(params, feats[:, :4], None, TOKENS)
    with pytest.raises(ValueError, match="mask must have shape"):
        model.answer(params, feats, jnp.ones((2, 4), bool), TOKENS)
    with pytest.raises(ValueError, match="QAConfig.question"):
        QAConfig(question="lstm")
    with pytest.raises(ValueError, match="QAConfig.num_answers"):
        QAConfig(num_answers=0)
