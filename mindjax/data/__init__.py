"""The EQA dataset: questions and answers from house ground truth, target viewpoints,
expert demonstrations and spawns, splits by house, stored versioned on disk."""

from mindjax.data.config import FORMAT_VERSION, PRESETS, SPLITS, DataConfig, preset
from mindjax.data.questions import QUESTION_TYPES, Question, answer_from_ground_truth, generate_questions
from mindjax.data.storage import Dataset, DatasetError, load_dataset, verify
from mindjax.data.vocab import ANSWER_VOCAB, QUESTION_VOCAB, Vocab, decode, encode, tokenize

__all__ = [
    "ANSWER_VOCAB", "FORMAT_VERSION", "PRESETS", "QUESTION_TYPES", "QUESTION_VOCAB", "SPLITS", "DataConfig",
    "Dataset", "DatasetError", "Question", "Vocab", "answer_from_ground_truth", "decode", "encode",
    "generate_questions", "load_dataset", "preset", "tokenize", "verify",
]
