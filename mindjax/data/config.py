"""DataConfig: every knob of dataset generation, validated at construction, and the presets."""

from __future__ import annotations

import dataclasses

from mindjax import checks
from mindjax.scenes.config import HouseConfig

FORMAT_VERSION = 5  # 5: recovery demonstrations (4: viewpoints inside the question's room; 3: could be past a doorway;
#   2: spawns from the stop; 1: greedy expert)
SPLITS = ("train", "val", "test")


@dataclasses.dataclass(frozen=True)
class DataConfig:
    preset: str = "custom"
    n_houses: int = 36
    split_fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)  # train / val / test, by house
    max_per_type: int = 6  # questions drawn per type per house (0: every unambiguous question)
    max_actions: int = 200  # expert path budget (actions, stop included)
    frame_size: int = 64  # camera width = height for visibility checks
    min_visible: float = 0.02  # fraction of the frame the referent(s) must cover
    target_visible: float = 0.04  # viewpoints are drawn among candidates at least this visible
    view_range: tuple[float, float] = (0.4, 2.5)  # m from the referent's footprint to a viewpoint
    candidates: int = 32  # viewpoint candidates rendered per referent
    success_radius: float = 0.3  # m, replay must end this close to the viewpoint
    balance: bool = True  # answer balancing on (the default) or off
    min_answers: int = 2  # balancing drops question texts with fewer distinct answers
    balance_types: tuple[str, ...] = ("location", "preposition")  # types re-sampled by balancing
    max_questions: int = 0  # keep at most this many balanced questions in all (0: no cap)
    # recovery demonstrations (train split): per question, this many more expert paths to its target
    # viewpoint, each from a random pose (any heading) whose position lies recovery_range m from it
    recovery_demos: int = 1
    recovery_range: tuple[float, float] = (0.25, 3.0)

    def __post_init__(self):
        checks.positive_int(self, "n_houses", "max_actions", "frame_size", "candidates", "min_answers")
        checks.non_negative_int(self, "max_per_type", "max_questions", "recovery_demos")
        if self.n_houses < 3:
            checks.bad(self, "n_houses", "needs at least 3 houses (one per split)")
        fr = self.split_fractions
        if len(fr) != 3 or any(not isinstance(x, (int, float)) or x <= 0 for x in fr) or abs(sum(fr) - 1) > 1e-6:
            checks.bad(self, "split_fractions", "must be three positive fractions summing to 1")
        if self.max_actions <= 50:
            checks.bad(self, "max_actions", "must exceed 50 (the longest spawn, T-50)")
        for f in ("min_visible", "target_visible"):
            if not 0 < getattr(self, f) < 1:
                checks.bad(self, f, "must lie in (0, 1)")
        if self.target_visible < self.min_visible:
            checks.bad(self, "target_visible", f"must be >= min_visible={self.min_visible}")
        lo, hi = self.view_range
        if not 0 <= lo < hi:
            checks.bad(self, "view_range", "must be (lo, hi) with 0 <= lo < hi")
        lo, hi = self.recovery_range
        if not 0 <= lo < hi:
            checks.bad(self, "recovery_range", "must be (lo, hi) with 0 <= lo < hi")
        if not self.success_radius > 0:
            checks.bad(self, "success_radius", "must be positive")
        checks.boolean(self, "balance")
        from mindjax.data.questions import QUESTION_TYPES

        if not isinstance(self.balance_types, tuple) or any(t not in QUESTION_TYPES for t in self.balance_types):
            checks.bad(self, "balance_types", f"must be a tuple of question types from {list(QUESTION_TYPES)}")

    @property
    def house_config(self) -> HouseConfig:
        return HouseConfig()

    def to_json(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_json(cls, d: dict) -> "DataConfig":
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = set(d) - set(fields)
        if unknown:
            raise ValueError(f"DataConfig: unknown field(s) {sorted(unknown)}")
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})


PRESETS = {
    # tests and the quickstart: the smallest preset, generated in minutes on two cores (docs/log.md)
    "tiny": DataConfig(preset="tiny", n_houses=30, max_per_type=5),
    "small": DataConfig(preset="small", n_houses=200, max_per_type=8),
    # three times small's houses to learn navigation from: about 1,500 CPU-seconds to generate,
    # some 13 minutes on two idle cores (docs/log.md)
    "medium": DataConfig(preset="medium", n_houses=600, max_per_type=8),
    # EQA v1's size: ~770 houses, ~9,000 questions (about 7,129 / 853 / 905)
    "paper": DataConfig(preset="paper", n_houses=770, max_per_type=0, split_fractions=(0.79, 0.1, 0.11),
                        max_questions=9000),
}


def preset(name: str, **overrides) -> DataConfig:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; known: {sorted(PRESETS)}")
    return dataclasses.replace(PRESETS[name], **overrides)
