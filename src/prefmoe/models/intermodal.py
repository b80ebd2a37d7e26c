"""The inter-modal encoder: two causal cross-attention pathways between the streams, then a per-step reward head.

PrefMMT has one; PrefMoE has K of them (experts=K), evaluated together as batched tensor ops.
"""

from __future__ import annotations

import torch
from torch import nn

from prefmoe.models.attention import CrossAttentionBlock, activation_layer
from prefmoe.models.config import ModelConfig
from prefmoe.models.layers import layer_norm, mlp


class InterModalLayer(nn.Module):
    def __init__(self, config: ModelConfig, hidden: int, experts: int | None) -> None:
        super().__init__()
        c = config
        args = (c.width, c.heads, hidden, c.activation, c.dropout, experts, c.attn_dropout)
        self.state_from_action = CrossAttentionBlock(*args)
        self.action_from_state = CrossAttentionBlock(*args)

    def forward(self, zs: torch.Tensor, za: torch.Tensor, mask: torch.Tensor, last_only: bool = False
                ) -> tuple[torch.Tensor, torch.Tensor]:
        # Eqs. 7-8: state queries over action keys/values, action queries over state keys/values (causal M)
        return (self.state_from_action(zs, za, mask, last_only=last_only),
                self.action_from_state(za, zs, mask, last_only=last_only))


class InterModalEncoder(nn.Module):
    """(x~S, x~A) -> r_{1:T}: L_inter layers of both pathways, r_t = MLP(concat(z^S_t, z^A_t)), step-aligned.

    Inputs (*, B, T, d) with * = () for one encoder, or (K,) (or (1,), shared by all) for K experts; output
    (B, T) or (K, B, T). Causal: r_t depends on steps <= t only.
    """

    def __init__(self, config: ModelConfig, experts: int | None = None, hidden: int | None = None) -> None:
        super().__init__()
        c = config
        hidden = hidden or c.inter_hidden
        self.layers = nn.ModuleList(InterModalLayer(c, hidden, experts) for _ in range(c.inter_layers))
        self.ln_s = layer_norm(c.width, experts)
        self.ln_a = layer_norm(c.width, experts)
        self.head = mlp([2 * c.width, c.width, 1], lambda: activation_layer(c.activation), stack=experts)

    def forward(self, xs: torch.Tensor, xa: torch.Tensor, mask: torch.Tensor, last_only: bool = False
                ) -> torch.Tensor:
        """r (*, B, T); with last_only, r (*, B, 1) at the last step only (the final layer computes only its query)."""
        zs, za = xs, xa  # (*, B, T, d)
        for i, layer in enumerate(self.layers):
            zs, za = layer(zs, za, mask, last_only=last_only and i == len(self.layers) - 1)
        z = torch.cat([self.ln_s(zs), self.ln_a(za)], dim=-1)  # (*, B, T, 2d)
        return self.head(z).squeeze(-1)  # (*, B, T)
