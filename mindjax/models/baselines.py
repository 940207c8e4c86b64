"""Baselines, as config switches of the MIND models (no copies of their code).

- Blindfold: `QAModel` with `use_vision=False` and a bag-of-words question
  encoder (`QuestionConfig(kind="bow")`): it answers from the question alone.
  `Blindfold(...).answer(params, None, None, question)`.
- PACMAN: `Navigator` with `use_mind=False`: the planner has no imagery input.
"""

from __future__ import annotations

import dataclasses

from mindjax.models.navigator import Navigator, NavigatorConfig
from mindjax.models.qa import QAConfig, QAModel
from mindjax.models.question import QuestionConfig


def blindfold_config(question: QuestionConfig = QuestionConfig(), **kwargs) -> QAConfig:
    """QAConfig of the blindfold baseline: question-only, bag-of-words."""
    return QAConfig(question=dataclasses.replace(question, kind="bow"), use_vision=False, **kwargs)


def Blindfold(question: QuestionConfig = QuestionConfig(), **kwargs) -> QAModel:
    return QAModel(blindfold_config(question, **kwargs))


def pacman_config(**kwargs) -> NavigatorConfig:
    """NavigatorConfig of PACMAN: the navigator without the MIND input."""
    return NavigatorConfig(use_mind=False, **kwargs)


def PACMAN(**kwargs) -> Navigator:
    return Navigator(pacman_config(**kwargs))
