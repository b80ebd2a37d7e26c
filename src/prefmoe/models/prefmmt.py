"""PrefMMT (Zhao et al. 2025): a multimodal transformer reward model over separate state and action streams.

The paper's design (REFERENCE section 3), not the public code's: real Q/K/V projections in the cross-attention and
per-step rewards aligned with time steps.
"""

from __future__ import annotations

import torch

from prefmoe.models.attention import attention_mask
from prefmoe.models.backbone import IntraModalBackbone
from prefmoe.models.base import RewardModel, RewardOutput, register_model
from prefmoe.models.config import ModelConfig
from prefmoe.models.intermodal import InterModalEncoder


@register_model("prefmmt")
class PrefMMT(RewardModel):
    """r_t = MLP(concat(z^S_t, z^A_t)) after intra- and inter-modal causal encoders; rho = sum_t r_t (Eq. 9, K = 1).

    `inter_hidden` overrides the inter-modal feed-forward width (the prefmmt-wide control uses it).
    """

    def __init__(self, config: ModelConfig, obs_dim: int, act_dim: int, inter_hidden: int | None = None) -> None:
        super().__init__(config, obs_dim, act_dim)
        self.backbone = IntraModalBackbone(config, obs_dim, act_dim)
        self.inter = InterModalEncoder(config, hidden=inter_hidden)

    def forward(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                mask: torch.Tensor) -> RewardOutput:
        self.check_inputs(observations, actions, timesteps, mask)
        attn_mask = attention_mask(mask, causal=True)  # (B, 1, T, T)
        xs, xa = self.backbone(self.normalizer(observations), actions, timesteps, attn_mask)  # (B, T, d) each
        rewards = self.inter(xs, xa, attn_mask) * mask  # (B, T), 0 at padding
        return RewardOutput(rewards=rewards, score=rewards.sum(dim=1), aux_loss=rewards.new_zeros(()))

    def last_step_rewards(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                          mask: torch.Tensor) -> torch.Tensor:
        """(B,) r at the last position, equal to forward's: the final inter-modal layer computes only that query."""
        self.check_inputs(observations, actions, timesteps, mask)
        attn_mask = attention_mask(mask, causal=True)  # (B, 1, T, T)
        xs, xa = self.backbone(self.normalizer(observations), actions, timesteps, attn_mask)  # (B, T, d) each
        return self.inter(xs, xa, attn_mask, last_only=True)[:, -1] * mask[:, -1]  # (B,)
