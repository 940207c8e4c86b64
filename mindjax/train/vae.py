"""Stage `vae`: the mental autoencoder (beta-VAE) on frames at random poses of the expert paths
(Adam, lr 1e-4 as in the paper; `VAEStageConfig.beta` weighs the KL term, `free_bits` the nats
per latent dimension it leaves free)."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax

from mindjax import checks
from mindjax.train.stage import Stage, StageConfig, frame_on_path


@dataclasses.dataclass(frozen=True)
class VAEStageConfig(StageConfig):
    batch_size: int = 32
    lr: float = 1e-4  # the paper's
    beta: float = 1.0  # weight of the KL term (beta-VAE)
    # nats per latent dimension the KL term does not charge (VAE.loss; Kingma et al. 2016): against
    # posterior collapse; 2 reconstructs held-out frames better than 0 and its codes are easier to imagine (docs/log.md)
    free_bits: float = 2.0

    def __post_init__(self):
        super().__post_init__()
        checks.number(self, "beta", "free_bits", allow_zero=True)


class Data(NamedTuple):
    rgb: jax.Array  # (B, H, W, 3) one frame per question


def prepare(ctx, params, extra, batch, key):
    return Data(rgb=frame_on_path(ctx, batch.questions, key).rgb[:, 0])


def loss(ctx, params, extra, data, key):
    total, terms = ctx.agent.vae.loss(params["vae"], key, data.rgb, beta=ctx.config.beta,
                                      free_bits=ctx.config.free_bits)
    return total, terms, {}


STAGE = Stage(name="vae", config=VAEStageConfig, trains=("vae",), needs=(), prepare=prepare, loss=loss, Data=Data,
              key_metric="recon", frames=lambda ctx: ctx.config.batch_size)
