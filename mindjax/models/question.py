"""Question encoders over padded token ids.

`kind="lstm"` (default, as in EmbodiedQA): an embedding, then a `layers`-layer
(2) LSTM; the encoding is the top layer's hidden state after the last real
token. `kind="bow"`: the mean of the token embeddings (the blindfold
baseline's bag of words) through a tanh layer of the same width. Padding is
trailing: `mask` (..., L) is True on real tokens; when omitted it is
`tokens != pad_id`. An all-padding question encodes to the zero state (lstm)
or tanh(bias) (bow).

    qe = QuestionEncoder(QuestionConfig(vocab_size=V))
    params = qe.init(key)
    q = qe.encode(params, tokens, mask)        # (..., hidden)
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax.numpy as jnp

from mindjax import checks
from mindjax.data.vocab import MAX_QUESTION_TOKENS, QUESTION_VOCAB
from mindjax.models import _common as C


@dataclasses.dataclass(frozen=True)
class QuestionConfig:
    vocab_size: int = len(QUESTION_VOCAB.tokens)  # the dataset's question vocabulary
    max_len: int = MAX_QUESTION_TOKENS  # token slots of a padded question (used for init)
    embed_dim: int = 64
    hidden: int = 128  # size of the encoding
    layers: int = 2
    kind: str = "lstm"  # "lstm" | "bow"
    pad_id: int = 0

    def __post_init__(self):
        checks.positive_int(self, "vocab_size", "max_len", "embed_dim", "hidden", "layers")
        checks.one_of(self, "kind", ("lstm", "bow"))
        if isinstance(self.pad_id, bool) or not isinstance(self.pad_id, int) or not 0 <= self.pad_id < self.vocab_size:
            checks.bad(self, "pad_id", f"must be an integer in [0, vocab_size={self.vocab_size})")


class QuestionModule(nn.Module):
    config: QuestionConfig

    @nn.compact
    def __call__(self, tokens, mask):
        c = self.config
        lead = tokens.shape[:-1]
        tokens = tokens.reshape((-1, tokens.shape[-1]))
        mask = mask.reshape(tokens.shape)
        x = nn.Embed(c.vocab_size, c.embed_dim, name="embed")(tokens)
        if c.kind == "bow":
            w = mask.astype(x.dtype)[..., None]
            bag = jnp.sum(x * w, axis=-2) / jnp.maximum(jnp.sum(w, axis=-2), 1.0)
            out = nn.tanh(nn.Dense(c.hidden, name="bow")(bag))
        else:
            lengths = jnp.sum(mask.astype(jnp.int32), axis=-1)
            for i in range(c.layers):
                cell = nn.OptimizedLSTMCell(c.hidden, name=f"lstm{i}")
                (_, h), x = nn.RNN(cell, return_carry=True)(x, seq_lengths=lengths)
            out = h
        return out.reshape(tuple(lead) + (c.hidden,))


@dataclasses.dataclass(frozen=True)
class QuestionEncoder(C.PureModel):
    config: QuestionConfig = QuestionConfig()

    @property
    def module(self) -> QuestionModule:
        return QuestionModule(self.config)

    def _init_params(self, key):
        t = jnp.zeros((1, self.config.max_len), jnp.int32)
        return self.module.init(key, t, t > 0)["params"]

    def mask(self, tokens):
        return jnp.asarray(tokens) != self.config.pad_id

    def encode(self, params, tokens, mask=None):
        """tokens (..., L) int ids, mask (..., L) bool (trailing padding) -> (..., hidden) float32."""
        tokens = jnp.asarray(tokens, jnp.int32)
        mask = self.mask(tokens) if mask is None else jnp.asarray(mask, bool)
        if mask.shape != tokens.shape:
            raise ValueError(f"QuestionEncoder.encode: mask shape {tuple(mask.shape)} != tokens shape {tuple(tokens.shape)}")
        return self.module.apply({"params": params}, tokens, mask)
