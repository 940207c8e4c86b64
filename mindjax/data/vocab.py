"""Question and answer vocabularies and the tokenizer.

Both vocabularies are fixed by the catalogue (room types, colours, object
kinds, relations) and the question templates, not by the questions drawn, so
every dataset generated with the same code shares them. They are saved with
each dataset (`vocab.json`) and checked on load.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np

from mindjax.scenes.catalogue import COLOR_NAMES, OBJECT_NAMES, ROOM_TYPES

PAD, UNK, BOS, EOS = "<pad>", "<unk>", "<bos>", "<eos>"
SPECIALS = (PAD, UNK, BOS, EOS)
TEMPLATE_WORDS = ("what", "room", "is", "the", "located", "in", "color", "on", "above", "below", "next", "to", "?")
MAX_QUESTION_TOKENS = 16  # <bos> + words + <eos>, padded; the longest template fills 13


def words(name: str) -> list[str]:
    """The words a catalogue name is written with ("living_room" -> ["living", "room"])."""
    return name.replace("_", " ").split()


def tokenize(text: str) -> list[str]:
    """Lower-case words, with "?" as a token of its own."""
    return re.findall(r"[a-z]+|\?", text.lower())


@dataclasses.dataclass(frozen=True)
class Vocab:
    tokens: tuple[str, ...]

    def __post_init__(self):
        if len(set(self.tokens)) != len(self.tokens):
            raise ValueError("Vocab.tokens: duplicate tokens")
        object.__setattr__(self, "_index", {t: i for i, t in enumerate(self.tokens)})

    def __len__(self) -> int:
        return len(self.tokens)

    def id(self, token: str) -> int:
        return self._index.get(token, self._index.get(UNK, -1))

    def __contains__(self, token) -> bool:
        return token in self._index


def question_vocab() -> Vocab:
    seen = dict.fromkeys(SPECIALS)
    for w in TEMPLATE_WORDS:
        seen.setdefault(w)
    for name in (*ROOM_TYPES, *COLOR_NAMES, *OBJECT_NAMES):
        for w in words(name):
            seen.setdefault(w)
    return Vocab(tuple(seen))


def answer_vocab() -> Vocab:
    """Rooms, then colours, then object kinds (catalogue names)."""
    return Vocab((*ROOM_TYPES, *COLOR_NAMES, *OBJECT_NAMES))


QUESTION_VOCAB = question_vocab()
ANSWER_VOCAB = answer_vocab()


def encode(text: str, vocab: Vocab = QUESTION_VOCAB, length: int = MAX_QUESTION_TOKENS) -> np.ndarray:
    """Token ids <bos> w1 .. wn <eos>, padded with <pad> (id 0) to `length`."""
    ids = [vocab.id(BOS)] + [vocab.id(t) for t in tokenize(text)] + [vocab.id(EOS)]
    if len(ids) > length:
        raise ValueError(f"question {text!r} has {len(ids)} tokens, more than length={length}")
    return np.asarray(ids + [vocab.id(PAD)] * (length - len(ids)), np.int32)


def decode(ids, vocab: Vocab = QUESTION_VOCAB) -> str:
    out = [vocab.tokens[int(i)] for i in ids if vocab.tokens[int(i)] not in SPECIALS]
    return " ".join(out).replace(" ?", "?")
