"""The on-disk dataset format (version 5) and its reader: `load_dataset(path)` -> Dataset.

    DIR/manifest.json          format_version, generator config, seed, counts, sha256 + size of every file
    DIR/vocab.json             question and answer vocabularies
    DIR/houses.json            per house: index, seed, split, fingerprint, rooms
    DIR/report.json            balancing, blindfold accuracy, path lengths, dropped counts
    DIR/<split>/scene_*.npy    the split's houses as stacked SceneArrays fields (H, ...)
    DIR/<split>/house_seed.npy
    DIR/<split>/q_*.npy        its rows (Q, ...): tokens, answers, targets, expert actions and poses, spawns
    DIR/<split>/questions.json the rows' question texts and answers, readable

The paths are the minimum-action expert's (mindjax.sim.expert); spawns lie T actions before a path
reaches the target's position (`mindjax.data.spawns.spawn_index`); viewpoints lie inside the
question's room (since version 4). Version 5 adds the train split's *recovery demonstrations*:
rows after the questions', one per question (`DataConfig.recovery_demos`), each with its
question's text, answer and target and an expert path of its own from a random pose near the
viewpoint (`recovery_range`), `recovers` = its question's row (-1 on a question's own row). They
are never selected (`Split.selected`, `len(split)`: the questions); behaviour cloning adds them
(`mindjax.train.batches.BatchSampler(recovery=...)`). Older versions are refused with the reason and the command that
regenerates them (RETIRED_VERSIONS). Frames are not stored; re-render them from
poses with `mindjax.sim.camera.render`.
Every file is written with plain `np.save` / sorted JSON (`mindjax.data.writer.write_dataset`),
so a generation writes the same bytes every time. `load_dataset` checks the manifest and every
file's size and sha256 before anything is read.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os

import numpy as np

from mindjax.data.config import PRESETS, SPLITS, DataConfig
from mindjax.data.vocab import ANSWER_VOCAB, QUESTION_VOCAB

MANIFEST = "manifest.json"
KNOWN_VERSIONS = (5,)
# versions this mindjax once wrote but no longer reads, and why
RETIRED_VERSIONS = {1: "its expert paths come from the old greedy expert (zig-zag walks that turn to the "
                       "viewpoint's heading in place at the end); version 2 holds minimum-action paths",
                    2: "its T-10/30/50 spawns count the final turns on the spot from the stop, so half of its "
                       "T-10 spawns stand on the target already; version 3 counts them from the arrival at "
                       "the target's position",
                    3: "some of its target viewpoints lie outside the question's room (just past a doorway), "
                       "where even the expert's in-room metrics r_T and r_e are 0; version 4 draws them "
                       "inside the room",
                    4: "it holds no recovery demonstrations (expert paths from poses near the target, off the "
                       "expert's own way in), which behaviour cloning trains on since version 5"}
SCENE_FIELDS = ("box_center", "box_half", "box_rgba", "box_is_wall", "box_object", "box_mask", "room_rect",
                "room_type", "room_mask", "bounds", "wall_height", "free", "grid_origin", "cell_size", "n_boxes")
QUESTION_FIELDS = ("house", "type", "tokens", "answer", "referent", "subject", "room", "target_pose",
                   "target_visible", "start_pose", "actions", "n_actions", "expert_poses", "final_pose",
                   "final_visible", "spawn_pose", "spawn_valid", "spawn_d0", "d_start", "balanced", "recovers")


class DatasetError(ValueError):
    """A dataset on disk is missing, damaged or of an unknown format; the message names the file."""


def file_sha256(path: str) -> str:
    """The sha256 (hex) of a file's bytes, as the manifest records it."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def recovery_rows(recovers: np.ndarray, rows) -> np.ndarray:
    """The rows (indices) of the recovery demonstrations of question rows `rows` (indices or a
    boolean mask over the split), given the split's `recovers` field."""
    rows = np.asarray(rows)
    if rows.dtype == bool:
        rows = np.flatnonzero(rows)
    return np.flatnonzero(np.isin(recovers, rows))


def read_manifest(path: str) -> dict:
    mpath = os.path.join(path, MANIFEST)
    if not os.path.isdir(path):
        raise DatasetError(f"{path}: no such dataset folder")
    if not os.path.exists(mpath):
        raise DatasetError(f"{mpath}: missing (not a mindjax dataset, or its generation did not finish)")
    try:
        with open(mpath) as f:
            m = json.load(f)
    except (OSError, ValueError) as e:
        raise DatasetError(f"{mpath}: unreadable manifest ({e})") from None
    if not isinstance(m, dict) or "format_version" not in m or "files" not in m:
        raise DatasetError(f"{mpath}: not a dataset manifest (no format_version / files)")
    v = m["format_version"]
    if v in RETIRED_VERSIONS:
        cfg = m.get("config") if isinstance(m.get("config"), dict) else {}
        name = cfg.get("preset") if cfg.get("preset") in PRESETS else "NAME"
        raise DatasetError(f"{mpath}: dataset format version {v} is no longer read by this mindjax "
                           f"(it reads {list(KNOWN_VERSIONS)}): {RETIRED_VERSIONS[v]}. Regenerate it: "
                           f"mindjax data generate --preset {name} --out {path} --overwrite")
    if v not in KNOWN_VERSIONS:
        raise DatasetError(f"{mpath}: format version {v!r} is not known "
                           f"(this mindjax reads {list(KNOWN_VERSIONS)})")
    return m


def verify(path: str) -> dict:
    """Check the manifest and every listed file (presence, size, sha256); return the manifest."""
    m = read_manifest(path)
    for rel, meta in m["files"].items():
        p = os.path.join(path, rel)
        if not os.path.exists(p):
            raise DatasetError(f"{p}: missing (listed in {MANIFEST})")
        size = os.path.getsize(p)
        if size != meta["bytes"]:
            raise DatasetError(f"{p}: {'truncated' if size < meta['bytes'] else 'grown'} "
                               f"({size} bytes, manifest says {meta['bytes']})")
        if file_sha256(p) != meta["sha256"]:
            raise DatasetError(f"{p}: altered (sha256 differs from {MANIFEST})")
    try:
        DataConfig.from_json(m["config"])
    except (TypeError, ValueError) as e:
        raise DatasetError(f"{os.path.join(path, MANIFEST)}: bad generator config ({e})") from None
    return m


@dataclasses.dataclass
class Split:
    name: str
    scenes: dict  # field -> (H, ...) array
    house_seed: np.ndarray
    questions: dict  # field -> (Q, ...) array, the whole pool
    text: list
    answer_text: list
    selected: np.ndarray  # (Q,) bool: the questions of the dataset (balanced subset when balancing is on)
    # the distance fields to its questions' targets, solved on first use (mindjax.data.targets)
    target_fields: object = dataclasses.field(default=None, repr=False, compare=False)

    @property
    def n_houses(self) -> int:
        return len(self.house_seed)

    def __len__(self) -> int:
        return int(self.selected.sum())


@dataclasses.dataclass
class Dataset:
    path: str
    manifest: dict
    config: DataConfig
    splits: dict
    report: dict
    vocab: dict

    def __getitem__(self, split) -> Split:
        if split not in self.splits:
            raise KeyError(f"no split {split!r}; splits: {list(self.splits)}")
        return self.splits[split]


def _load_npy(p):
    try:
        return np.load(p, allow_pickle=False)
    except Exception as e:
        raise DatasetError(f"{p}: unreadable array ({e})") from None


def _load_json(p):
    try:
        with open(p) as f:
            return json.load(f)
    except Exception as e:
        raise DatasetError(f"{p}: unreadable JSON ({e})") from None


def load_dataset(path: str, verify_files: bool = True) -> Dataset:
    m = verify(path) if verify_files else read_manifest(path)
    cfg = DataConfig.from_json(m["config"])
    vocab = _load_json(os.path.join(path, "vocab.json"))
    if vocab.get("question") != list(QUESTION_VOCAB.tokens) or vocab.get("answer") != list(ANSWER_VOCAB.tokens):
        raise DatasetError(f"{os.path.join(path, 'vocab.json')}: vocabulary differs from this mindjax's")
    splits = {}
    for s in SPLITS:
        d = os.path.join(path, s)
        scenes = {f: _load_npy(os.path.join(d, f"scene_{f}.npy")) for f in SCENE_FIELDS}
        qs = {f: _load_npy(os.path.join(d, f"q_{f}.npy")) for f in QUESTION_FIELDS}
        qj = _load_json(os.path.join(d, "questions.json"))
        sel = (qs["balanced"] if cfg.balance else np.ones(len(qs["type"]), bool)) & (qs["recovers"] < 0)
        splits[s] = Split(s, scenes, _load_npy(os.path.join(d, "house_seed.npy")), qs, qj["text"], qj["answer"], sel)
    return Dataset(path, m, cfg, splits, _load_json(os.path.join(path, "report.json")), vocab)
