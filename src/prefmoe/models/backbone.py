"""The shared backbone of PrefMMT and PrefMoE: embedded state and action streams and their intra-modal encoders."""

from __future__ import annotations

import torch
from torch import nn

from prefmoe.models.attention import SelfAttentionBlock
from prefmoe.models.config import ModelConfig
from prefmoe.models.embedding import StepEmbedding


class IntraModalBackbone(nn.Module):
    """(s, a, t) -> (x~S, x~A): Eqs. 3-4, then one causal encoder of depth L_intra per modality.

    The encoders are per modality (the state stream and the action stream each have their own weights) and shared
    by all experts of PrefMoE. Causal: x~S_t and x~A_t depend on steps <= t only.
    """

    def __init__(self, config: ModelConfig, obs_dim: int, act_dim: int) -> None:
        super().__init__()
        c = config

        def encoder() -> nn.ModuleList:
            return nn.ModuleList(
                SelfAttentionBlock(c.width, c.heads, c.mlp_ratio * c.width, c.activation, c.dropout, c.attn_dropout)
                for _ in range(c.intra_layers)
            )

        self.embed = StepEmbedding(obs_dim, act_dim, c.width, c.max_timestep)
        self.drop = nn.Dropout(c.dropout)
        self.state_encoder = encoder()
        self.action_encoder = encoder()

    def forward(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                attn_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # observations normalized (B, T, obs_dim); attn_mask (B, 1, T, T) causal
        xs, xa = self.embed(observations, actions, timesteps)  # (B, T, d) each
        xs, xa = self.drop(xs), self.drop(xa)
        for block in self.state_encoder:
            xs = block(xs, attn_mask)
        for block in self.action_encoder:
            xa = block(xa, attn_mask)
        return xs, xa  # x~S, x~A (B, T, d)
