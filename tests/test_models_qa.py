"""The QA model (mindjax.models.qa) and the baselines (mindjax.models.baselines): shapes, masks,
spatial attention weights, product fusion (no answer from the question alone), dropout, the mental
image in place of the oldest frame, jit/vmap, gradients; the blindfold answers from the question
alone."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mindjax.data.vocab import ANSWER_VOCAB, QUESTION_VOCAB
from mindjax.models import Blindfold, QAConfig, QAModel, QuestionConfig, blindfold_config, with_mental_image

Q = QuestionConfig(vocab_size=30, max_len=6, embed_dim=8, hidden=12)
CFG = QAConfig(question=Q, image_dim=16, image_positions=4, hidden=12, num_answers=7)  # 4 cells x 4 channels
TOKENS = jnp.array([[3, 4, 5, 0, 0, 0], [7, 8, 9, 10, 0, 0]], jnp.int32)


@pytest.fixture(scope="module")
def qa():
    model = QAModel(CFG)
    params = model.init(jax.random.key(0))
    feats = jax.random.normal(jax.random.key(1), (2, 5, 16))
    return model, params, feats, jax.jit(model.answer)


def test_default_shapes():
    # sized from the dataset's vocabularies by default: one logit per answer a question can have
    model = QAModel()
    params = jax.eval_shape(model.init, jax.random.key(0))
    out = jax.eval_shape(model.answer, params, jnp.zeros((2, 5, 2048)), jnp.ones((2, 5), bool), TOKENS)
    assert out.shape == (2, len(ANSWER_VOCAB.tokens)) and out.dtype == jnp.float32
    assert params["question"]["embed"]["embedding"].shape[0] == len(QUESTION_VOCAB.tokens)
    assert params["question"]["lstm1"]["hi"]["kernel"].shape == (128, 128)


def test_answer_masks_and_attention(qa):
    model, params, feats, answer = qa
    mask = jnp.array([[True] * 5, [False, False, True, True, True]])
    logits = answer(params, feats, mask, TOKENS)
    assert logits.shape == (2, 7) and bool(jnp.all(jnp.isfinite(logits)))
    # a masked frame does not matter
    changed = feats.at[1, 0].set(100.0)
    np.testing.assert_allclose(answer(params, changed, mask, TOKENS), logits, atol=1e-5)
    attention = jax.jit(model.attention)  # (jitted: one program, not op by op)
    att = attention(params, feats, mask, TOKENS)
    np.testing.assert_allclose(att.sum(-1), 1.0, rtol=1e-5)
    assert np.all(np.asarray(att)[1, :2] == 0)
    # the attention is spatial: one weight per cell of every frame, summing to the frame's weight
    spatial = jax.jit(model.spatial_attention)(params, feats, mask, TOKENS)
    assert spatial.shape == (2, 5, 4)
    np.testing.assert_allclose(spatial.sum(-1), att, rtol=1e-5)
    assert float(np.ptp(np.asarray(spatial)[0, 0])) > 0  # cells of one frame are weighted apart
    # the attention has no position term: the frame order does not matter
    perm = jnp.array([4, 2, 0, 3, 1])
    np.testing.assert_allclose(answer(params, feats[:, perm], mask[:, perm], TOKENS), logits, atol=1e-5)
    # no frames at all: finite, zero attention
    none = jnp.zeros((2, 5), bool)
    assert bool(jnp.all(jnp.isfinite(answer(params, feats, none, TOKENS))))
    assert float(jnp.abs(attention(params, feats, none, TOKENS)).max()) == 0.0
    # vmap over examples = batched call
    lv = jax.jit(jax.vmap(lambda f, m, t: model.answer(params, f, m, t)))(feats, mask, TOKENS)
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


def test_frame_level_attention_is_a_switch(qa):
    import dataclasses

    _, _, feats, _ = qa
    model = QAModel(dataclasses.replace(CFG, attention="frame"))
    params = model.init(jax.random.key(0))
    mask = jnp.array([[True] * 5, [False, False, True, True, True]])
    spatial = model.spatial_attention(params, feats, mask, TOKENS)
    assert spatial.shape == (2, 5, 1)  # one weight per whole frame
    np.testing.assert_allclose(model.attention(params, feats, mask, TOKENS).sum(-1), 1.0, rtol=1e-5)
    assert params["image_proj"]["kernel"].shape == (16, 12)  # the whole map projected as one vector
    with pytest.raises(ValueError, match="QAConfig.attention"):
        QAConfig(attention="pixel")


def test_product_fusion_needs_the_image(qa):
    """With the image projection zeroed the attended image feature is 0, and through the product
    the question alone moves no logit: the answer cannot be read from the question text."""
    model, params, feats, answer = qa
    mask = jnp.ones((2, 5), bool)
    assert float(np.ptp(np.asarray(answer(params, feats, mask, TOKENS)), axis=0).max()) > 1e-4
    blind = jax.tree.map(lambda x: x, params)
    blind["image_proj"] = jax.tree.map(jnp.zeros_like, params["image_proj"])
    logits = answer(blind, feats, mask, TOKENS)
    np.testing.assert_allclose(logits[0], logits[1], atol=1e-6)  # two different questions, one answer
    # and for one question, other frames give other logits
    other = answer(params, feats[::-1], mask, TOKENS)
    assert float(jnp.abs(other - answer(params, feats, mask, TOKENS)).max()) > 1e-4


def test_dropout_only_with_a_key(qa):
    model, params, feats, answer = qa
    mask = jnp.ones((2, 5), bool)
    det = answer(params, feats, mask, TOKENS)
    np.testing.assert_allclose(model.answer(params, feats, mask, TOKENS, dropout_key=None), det, atol=1e-6)
    a = model.answer(params, feats, mask, TOKENS, dropout_key=jax.random.key(1))
    b = model.answer(params, feats, mask, TOKENS, dropout_key=jax.random.key(2))
    assert float(jnp.abs(a - b).max()) > 1e-5 and float(jnp.abs(a - det).max()) > 1e-5
    with pytest.raises(TypeError, match="typed PRNG key"):
        model.answer(params, feats, mask, TOKENS, dropout_key=jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="QAConfig.dropout"):
        QAConfig(dropout=1.0)
    with pytest.raises(ValueError, match="QAConfig.image_dim"):
        QAConfig(image_dim=30, image_positions=16)


def test_gradients_finite(qa):
    model, params, feats, _ = qa
    labels = jnp.array([1, 5])

    def loss(p, f):
        lp = jax.nn.log_softmax(model.answer(p, f, None, TOKENS))
        return -jnp.mean(jnp.take_along_axis(lp, labels[:, None], -1))

    gp, gf = jax.jit(jax.grad(loss, argnums=(0, 1)))(params, feats)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(gp))
    assert float(jnp.abs(gf).max()) > 0
    # every parameter receives a gradient
    dead = [jax.tree_util.keystr(p) for p, x in jax.tree_util.tree_leaves_with_path(gp) if not float(jnp.abs(x).max()) > 0]
    assert not dead, f"parameters with an all-zero gradient: {dead}"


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
