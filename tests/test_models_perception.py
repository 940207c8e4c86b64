"""The multi-task image encoder (mindjax.models.perception) and the question encoder
(mindjax.models.question): shapes at 64x64 and 224x224, semantic labels from camera
segmentation, finite loss gradients, padding invariance of the question encoding."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mindjax.models import (
    NUM_SEMANTIC_CLASSES, SEMANTIC_CLASSES, PerceptionCNN, PerceptionConfig, QuestionConfig, QuestionEncoder,
    box_classes, semantic_labels,
)
from mindjax.models import perception as P
from model_helpers import numpy_params

SMALL = PerceptionConfig(channels=(8, 8, 16, 16))  # a 4x4x16 map: features of 256


@pytest.fixture(scope="module")
def small():
    cnn = PerceptionCNN(SMALL)
    return cnn, numpy_params(cnn)


@pytest.mark.parametrize("size", [64, 224])
def test_default_shapes(size):
    cnn = PerceptionCNN(PerceptionConfig(image_size=size))
    params = numpy_params(cnn)
    out = jax.jit(cnn.predict)(params, jnp.full((1, size, size, 3), 0.5))
    cells = (size // 16) ** 2
    assert out["features"].shape == (1, cells * 128) and out["features"].dtype == jnp.float32
    assert out["rgb"].shape == (1, size, size, 3)
    assert out["depth"].shape == (1, size, size)
    assert out["semantic_logits"].shape == (1, size, size, NUM_SEMANTIC_CLASSES)


def test_features_jit_vmap(small):
    cnn, params = small
    x = jax.random.uniform(jax.random.key(1), (2, 3, 64, 64, 3))
    f = jax.jit(cnn.features)(params, x)
    assert f.shape == (2, 3, SMALL.feature_dim) and SMALL.feature_dim == 16 * 16
    # the features are the encoder's last conv map itself, flattened row-major: nothing untrained after it
    x0 = x[0, 0][None]
    z = cnn.module.apply({"params": params}, x0, method=P._PerceptionModule.encode_map)
    np.testing.assert_allclose(f[0, 0], np.asarray(z).reshape(-1), atol=1e-5)
    fv = jax.vmap(lambda xi: cnn.features(params, xi))(x)
    np.testing.assert_allclose(fv, f, atol=1e-5)
    np.testing.assert_allclose(jax.jit(cnn.predict)(params, x[0])["features"], f[0], atol=1e-5)


def test_semantic_labels():
    seg = jnp.array([[-1, -2, -3, 0], [1, 2, 3, 2]], jnp.int32)
    sofa, fridge = SEMANTIC_CLASSES.index("sofa"), SEMANTIC_CLASSES.index("refrigerator")
    box_class = jnp.array([P.CLASS_WALL, sofa, fridge, P.CLASS_DOOR_FRAME], jnp.int32)
    lab = jax.jit(semantic_labels)(seg, box_class)
    np.testing.assert_array_equal(lab, [[P.CLASS_FLOOR, P.CLASS_CEILING, P.CLASS_VOID, P.CLASS_WALL],
                                        [sofa, fridge, P.CLASS_DOOR_FRAME, fridge]])
    assert SEMANTIC_CLASSES[P.CLASS_WALL] == "wall" and len(SEMANTIC_CLASSES) == NUM_SEMANTIC_CLASSES
    # every catalogue kind is its own class, after void, floor, ceiling, wall and door frame
    from mindjax.scenes.catalogue import OBJECT_NAMES
    assert SEMANTIC_CLASSES[P.FIRST_KIND_CLASS:] == OBJECT_NAMES and NUM_SEMANTIC_CLASSES == 5 + len(OBJECT_NAMES)


def test_box_classes_of_a_house():
    from mindjax.scenes.generator import generate_house
    from mindjax.scenes import HouseConfig

    house = generate_house(3, HouseConfig(max_rooms=3))
    bc = box_classes(house, 128)
    n = len(house.box_object)
    assert bc.shape == (128,) and bc.dtype == np.int32
    assert np.all(bc[n:] == P.CLASS_VOID)
    walls = np.asarray(house.box_object) < 0
    bottom = np.asarray(house.box_center)[:, 2] - np.asarray(house.box_half)[:, 2]
    lintel = walls & (bottom > 1e-3)
    assert lintel.sum() == len(house.doors) > 0  # one lintel over every doorway
    assert np.all(bc[:n][lintel] == P.CLASS_DOOR_FRAME) and np.all(bc[:n][walls & ~lintel] == P.CLASS_WALL)
    for o in house.objects:
        assert all(SEMANTIC_CLASSES[bc[b]] == o.kind for b in o.boxes)
    with pytest.raises(ValueError, match="max_boxes"):
        box_classes(house, 4)


def test_loss_and_gradients(small):
    cnn, params = small
    k1, k2, k3 = jax.random.split(jax.random.key(2), 3)
    frames = jax.random.uniform(k1, (2, 64, 64, 3))
    depth = jax.random.uniform(k2, (2, 64, 64), maxval=8.0)
    labels = jax.random.randint(k3, (2, 64, 64), 0, NUM_SEMANTIC_CLASSES)
    (total, parts), g = jax.jit(jax.value_and_grad(cnn.loss, has_aux=True))(params, frames, depth, labels)
    assert set(parts) == {"rgb", "depth", "semantic"}
    np.testing.assert_allclose(total, parts["rgb"] + parts["depth"] + parts["semantic"], rtol=1e-5)
    # near-uniform logits at init: the cross-entropy is about log(K)
    assert abs(float(parts["semantic"]) - np.log(NUM_SEMANTIC_CLASSES)) < 0.5
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(g))
    # every parameter receives a gradient (a layer after the map that no head reads would get none)
    dead = [jax.tree_util.keystr(p) for p, x in jax.tree_util.tree_leaves_with_path(g) if not float(jnp.abs(x).max()) > 0]
    assert not dead, f"parameters with an all-zero gradient: {dead}"


def test_perception_config_checks():
    with pytest.raises(ValueError, match="PerceptionConfig.image_size"):
        PerceptionConfig(image_size=100)
    with pytest.raises(ValueError, match="PerceptionConfig.depth_weight"):
        PerceptionConfig(depth_weight=-1.0)
    with pytest.raises(ValueError, match="image_size=64"):
        PerceptionCNN(SMALL).features(None, jnp.zeros((1, 224, 224, 3)))


# --- question encoder ---------------------------------------------------------------------------

QSMALL = QuestionConfig(vocab_size=20, max_len=6, embed_dim=8, hidden=12)


@pytest.fixture(scope="module")
def question():
    qe = QuestionEncoder(QSMALL)
    return qe, qe.init(jax.random.key(0)), jax.jit(qe.encode)


def test_question_shapes_and_two_layers(question):
    qe, params, enc = question
    tokens = jnp.array([[3, 4, 5, 0, 0, 0], [7, 8, 9, 10, 11, 12]], jnp.int32)
    q = enc(params, tokens)
    assert q.shape == (2, 12) and q.dtype == jnp.float32
    assert set(params) == {"embed", "lstm0", "lstm1"}
    assert qe.encode(params, tokens[None]).shape == (1, 2, 12)


def test_question_padding_mask(question):
    qe, params, enc = question
    a = jnp.array([[3, 4, 5, 0, 0, 0]], jnp.int32)
    b = jnp.array([[3, 4, 5, 0, 0, 0, 0, 0, 0]], jnp.int32)  # more padding
    c = jnp.array([[3, 4, 5, 19, 19, 19]], jnp.int32)  # junk after the mask
    qa = enc(params, a)
    np.testing.assert_allclose(enc(params, b), qa, atol=1e-6)
    np.testing.assert_allclose(enc(params, c, jnp.array([[1, 1, 1, 0, 0, 0]], bool)), qa, atol=1e-6)
    assert float(jnp.abs(enc(params, c) - qa).max()) > 1e-4  # without the mask the extra tokens count
    # vmap over questions
    qv = jax.vmap(lambda t: qe.encode(params, t))(jnp.concatenate([a, c]))
    np.testing.assert_allclose(qv[0], qa[0], atol=1e-6)
    g = jax.jit(jax.grad(lambda p: jnp.sum(qe.encode(p, c) ** 2)))(params)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(g))


def test_question_config_checks():
    with pytest.raises(ValueError, match="QuestionConfig.kind"):
        QuestionConfig(kind="gru")
    with pytest.raises(ValueError, match="QuestionConfig.pad_id"):
        QuestionConfig(vocab_size=4, pad_id=4)
    with pytest.raises(ValueError, match="mask shape"):
        QuestionEncoder(QSMALL).encode(None, jnp.zeros((1, 6), jnp.int32), jnp.ones((1, 5), bool))
