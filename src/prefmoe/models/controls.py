"""Controls that tell routing from capacity: PrefMoE's K experts averaged with fixed weights (their scores, or for
the likelihood-mixing variant their likelihoods), and PrefMMT widened to PrefMoE's parameter count."""

from __future__ import annotations

from typing import Any, ClassVar

import torch

from prefmoe.models.base import register_model
from prefmoe.models.config import ModelConfig
from prefmoe.models.expert_rewards import POPULATION
from prefmoe.models.prefmmt import PrefMMT
from prefmoe.models.prefmoe import PrefMoE
from prefmoe.models.router import UniformGate


@register_model("prefmoe-uniform")
class UniformPrefMoE(PrefMoE):
    """PrefMoE with g = 1/K for every segment and no router parameters; L_bal is 0."""

    def __init__(self, config: ModelConfig, obs_dim: int, act_dim: int) -> None:
        super().__init__(config, obs_dim, act_dim)
        self.router = UniformGate(config.experts)


@register_model("prefmoe-uniform-likelihood")
class UniformLikelihoodPrefMoE(UniformPrefMoE):
    """prefmoe-router-likelihood's control without routing: P(y | pair) = (1/K) sum_k sigmoid(rho_k(sigma_1) -
    rho_k(sigma_0)), the experts' likelihoods mixed with g = 1/K for every pair; it relabels with their mean
    (`population`), as the routed variant relabels with its load-weighted one. What the routed variant gains over
    it is routing; what it gains over prefmoe-uniform is the mixture of likelihoods."""

    model_defaults: ClassVar[dict[str, Any]] = {"gate_mixes": "likelihoods"}
    default_reward: ClassVar[str | None] = POPULATION


def matched_inter_hidden(config: ModelConfig, obs_dim: int, act_dim: int) -> int:
    """The inter-modal feed-forward width at which PrefMMT has as many parameters as PrefMoE with this config.

    The count is affine in that width, so two probes on the meta device (no memory, no init cost) solve it.
    """
    with torch.device("meta"):
        target = PrefMoE(config, obs_dim, act_dim).n_parameters()
        c1 = PrefMMT(config, obs_dim, act_dim, inter_hidden=1).n_parameters()
        c2 = PrefMMT(config, obs_dim, act_dim, inter_hidden=2).n_parameters()
    per_unit = c2 - c1
    return max(1, round((target - (c1 - per_unit)) / per_unit))


@register_model("prefmmt-wide")
class WidePrefMMT(PrefMMT):
    """PrefMMT whose inter-modal feed-forward layers are widened to PrefMoE's parameter count at `config`.

    `model.config` stays the given config, so a checkpoint's config rebuilds the same widths.
    """

    def __init__(self, config: ModelConfig, obs_dim: int, act_dim: int) -> None:
        super().__init__(config, obs_dim, act_dim, inter_hidden=matched_inter_hidden(config, obs_dim, act_dim))
