"""The question-answering model (EmbodiedQA's attention VQA; the paper's Sec. 4.3).

It reads the perception feature maps of the last `num_frames` (5) frames, oldest first, with a
mask (False: no frame yet), and the question tokens. Each frame's flattened map (`image_dim` =
`image_positions` cells of image_dim / image_positions channels; see
mindjax.models.perception) is projected cell by cell to `hidden` by the model's own trainable
layer. The question, encoded and projected to `hidden`, conditions a spatial attention over every
cell of every valid frame (a softmax over frames x cells of the scaled dot product of the cell
with the question's key), so the answerer can look at the referent where it is in the frame.
(`attention="frame"`: one weight per whole frame, the map projected as one vector — EmbodiedQA's
frame-level attention, kept as the ablation it is measured against.) The attended image feature
and the question are fused by an element-wise product (EmbodiedQA's
VQA): no answer can be read from the question alone through that product, the image must
contribute. Dropout (`dropout`) before and after the classifier's hidden layer; it is applied
only when `answer` is given a key (training).

The planned reward compares P(o* | I^-4..I^0) with P(o* | I^-3..I^0, M_t): the mental image M_t
(decoded by the VAE, encoded by the frozen perception CNN) takes the place of the oldest frame —
`with_mental_image(frame_feats, mask, mental_feat)` builds that input (the frames shift one slot
older and M_t takes the newest slot; the attention has no position term over frames, so only the
set matters).

`use_vision=False` with a bag-of-words question encoder is the blindfold baseline
(mindjax.models.baselines): the classifier reads the question projection itself.

    qa = QAModel(QAConfig(question=QuestionConfig(vocab_size=V), num_answers=A))
    params = qa.init(key)
    logits = qa.answer(params, frame_feats, mask, question)   # (..., 5, F), (..., 5), (..., L) -> (..., A)
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from mindjax import checks
from mindjax.data.vocab import ANSWER_VOCAB
from mindjax.models import _common as C
from mindjax.models.question import QuestionConfig, QuestionModule


@dataclasses.dataclass(frozen=True)
class QAConfig:
    question: QuestionConfig = QuestionConfig()
    image_dim: int = 2048  # PerceptionConfig.feature_dim: the flattened feature map
    image_positions: int = 16  # PerceptionConfig.feature_positions: cells of that map
    num_frames: int = 5
    hidden: int = 256  # val accuracy rises little past 256 for twice the time (docs/log.md)
    # the dataset's answer vocabulary (the paper's has 172 answers; these houses' catalogue gives fewer)
    num_answers: int = len(ANSWER_VOCAB.tokens)
    dropout: float = 0.5  # rate, in training only (EmbodiedQA's VQA)
    attention: str = "spatial"  # "spatial": over every cell of every frame; "frame": over whole frames
    use_vision: bool = True  # False: question only (the blindfold baseline)

    def __post_init__(self):
        if not isinstance(self.question, QuestionConfig):
            checks.bad(self, "question", "must be a QuestionConfig")
        checks.positive_int(self, "image_dim", "image_positions", "num_frames", "hidden", "num_answers")
        if self.image_dim % self.image_positions:
            checks.bad(self, "image_dim", f"must be a multiple of image_positions={self.image_positions}")
        if isinstance(self.dropout, bool) or not isinstance(self.dropout, (int, float)) or not 0 <= self.dropout < 1:
            checks.bad(self, "dropout", "must lie in [0, 1)")
        if not isinstance(self.use_vision, bool):
            checks.bad(self, "use_vision", "must be a bool")
        checks.one_of(self, "attention", ("spatial", "frame"))


class _QAModule(nn.Module):
    config: QAConfig

    @nn.compact
    def __call__(self, frame_feats, mask, tokens, token_mask, deterministic: bool = True):
        c = self.config
        q = nn.relu(nn.Dense(c.hidden, name="question_proj")(QuestionModule(c.question, name="question")(tokens, token_mask)))
        if c.use_vision:
            n, p = c.num_frames, c.image_positions
            if c.attention == "frame":  # one vector per frame: the whole map through the projection
                p = 1
            cells = frame_feats.reshape(frame_feats.shape[:-1] + (p, c.image_dim // p))  # (..., N, P, C)
            v = nn.relu(nn.Dense(c.hidden, name="image_proj")(cells))  # (..., N, P, hidden)
            key = nn.Dense(c.hidden, name="attention_query")(q)
            sim = jnp.einsum("...npc,...c->...np", v, key) / jnp.sqrt(float(c.hidden))
            sim = jnp.where(mask[..., None], sim, -1e9).reshape(sim.shape[:-2] + (n * p,))
            att = jax.nn.softmax(sim, axis=-1) * jnp.any(mask, axis=-1, keepdims=True)
            att = att.reshape(att.shape[:-1] + (n, p))
            ctx = jnp.einsum("...np,...npc->...c", att, v)
            x = ctx * q
        else:
            att = None
            x = q
        x = nn.Dropout(c.dropout, deterministic=deterministic)(x)
        x = nn.relu(nn.Dense(c.hidden, name="classifier_hidden")(x))
        x = nn.Dropout(c.dropout, deterministic=deterministic)(x)
        return nn.Dense(c.num_answers, name="classifier_out")(x), att


def with_mental_image(frame_feats, mask, mental_feat):
    """Drop the oldest frame (slot 0), shift the rest one slot older and put the mental image's
    feature (..., F) in the newest slot: the QA input I^-3..I^0, M_t of the planned reward."""
    feats = jnp.concatenate([frame_feats[..., 1:, :], mental_feat[..., None, :]], axis=-2)
    m = jnp.concatenate([mask[..., 1:], jnp.ones(mask.shape[:-1] + (1,), bool)], axis=-1)
    return feats, m


@dataclasses.dataclass(frozen=True)
class QAModel(C.PureModel):
    config: QAConfig = QAConfig()

    @property
    def module(self) -> _QAModule:
        return _QAModule(self.config)

    def _init_params(self, key):
        c = self.config
        t = jnp.zeros((1, c.question.max_len), jnp.int32)
        return self.module.init(key, jnp.zeros((1, c.num_frames, c.image_dim)), jnp.ones((1, c.num_frames), bool),
                                t, t > 0)["params"]

    def _inputs(self, frame_feats, mask, question, question_mask):
        c = self.config
        tokens = jnp.asarray(question, jnp.int32)
        tmask = tokens != c.question.pad_id if question_mask is None else jnp.asarray(question_mask, bool)
        if not c.use_vision:
            return jnp.zeros(tokens.shape[:-1] + (c.num_frames, c.image_dim)), jnp.zeros(tokens.shape[:-1] + (c.num_frames,), bool), tokens, tmask
        where = "QAModel.answer"
        if frame_feats is None or frame_feats.ndim < 2 or tuple(frame_feats.shape[-2:]) != (c.num_frames, c.image_dim):
            raise ValueError(f"{where}: frame_feats must have shape (..., {c.num_frames}, {c.image_dim}) "
                             f"(QAConfig.num_frames, QAConfig.image_dim) (got {None if frame_feats is None else tuple(frame_feats.shape)})")
        mask = jnp.ones(frame_feats.shape[:-1], bool) if mask is None else jnp.asarray(mask, bool)
        if mask.shape != frame_feats.shape[:-1]:
            raise ValueError(f"{where}: mask must have shape {tuple(frame_feats.shape[:-1])} (got {tuple(mask.shape)})")
        return jnp.asarray(frame_feats, jnp.float32), mask, tokens, tmask

    def answer(self, params, frame_feats, mask, question, question_mask=None, dropout_key=None):
        """Answer logits (..., num_answers). frame_feats (..., num_frames, image_dim), oldest first;
        mask (..., num_frames) bool (None: all valid); question (..., L) token ids, padding = pad_id.
        With use_vision=False, frame_feats and mask are ignored (pass None). `dropout_key` (typed):
        training mode, dropout on; None (evaluation): deterministic."""
        inputs = self._inputs(frame_feats, mask, question, question_mask)
        if dropout_key is None:
            logits, _ = self.module.apply({"params": params}, *inputs)
        else:
            C.require_key(dropout_key, "QAModel.answer")
            logits, _ = self.module.apply({"params": params}, *inputs, deterministic=False,
                                          rngs={"dropout": dropout_key})
        return logits

    def spatial_attention(self, params, frame_feats, mask, question, question_mask=None):
        """The attention weights (..., num_frames, image_positions) over every cell of every frame
        (they sum to 1 over the valid frames; zeros where masked); (..., num_frames, 1) with
        attention="frame"."""
        if not self.config.use_vision:
            raise ValueError("QAModel.attention: QAConfig.use_vision=False has no attention")
        return self.module.apply({"params": params}, *self._inputs(frame_feats, mask, question, question_mask))[1]

    def attention(self, params, frame_feats, mask, question, question_mask=None):
        """The attention weights (..., num_frames) over the frames (zeros where masked)."""
        return jnp.sum(self.spatial_attention(params, frame_feats, mask, question, question_mask), axis=-1)
