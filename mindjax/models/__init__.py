"""Models as pure functions over explicit parameter pytrees (Flax Linen via init/apply).

    VAE / VAEConfig                        mental autoencoder (beta-VAE)
    ImageryModel / ImageryConfig, Mixture  MDN-RNN imagery model; log_prob, sample
    PerceptionCNN / PerceptionConfig       multi-task image encoder (rgb, depth, semantic classes)
    QuestionEncoder / QuestionConfig       2-layer LSTM (or bag-of-words) over token ids
    Navigator / NavigatorConfig            PACMAN planner + controller, optionally fed MIND's h_t
    QAModel / QAConfig                     attention over the last 5 frame features + question
    Blindfold, PACMAN                      baselines as config switches
"""

from mindjax.models.baselines import PACMAN, Blindfold, blindfold_config, pacman_config
from mindjax.models.imagery import ImageryConfig, ImageryModel, Mixture, log_prob, mixture_from_raw, sample
from mindjax.models.navigator import Navigator, NavigatorConfig, PolicyCarry, PolicyOutput
from mindjax.models.perception import (
    NUM_SEMANTIC_CLASSES, SEMANTIC_CLASSES, PerceptionCNN, PerceptionConfig, box_classes, observation, semantic_labels,
)
from mindjax.models.qa import QAConfig, QAModel, with_mental_image
from mindjax.models.question import QuestionConfig, QuestionEncoder
from mindjax.models.vae import VAE, VAEConfig, gaussian_sample, kl_divergence

__all__ = [
    "VAE", "VAEConfig", "kl_divergence", "gaussian_sample",
    "ImageryModel", "ImageryConfig", "Mixture", "log_prob", "sample", "mixture_from_raw",
    "PerceptionCNN", "PerceptionConfig", "SEMANTIC_CLASSES", "NUM_SEMANTIC_CLASSES", "box_classes", "observation",
    "semantic_labels",
    "QuestionEncoder", "QuestionConfig",
    "Navigator", "NavigatorConfig", "PolicyCarry", "PolicyOutput",
    "QAModel", "QAConfig", "with_mental_image",
    "Blindfold", "blindfold_config", "PACMAN", "pacman_config",
]
