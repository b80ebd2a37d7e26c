"""Preference Transformer (Kim et al. 2023): a causal transformer over interleaved state/action tokens, then the
preference attention layer.

`rewards` is the per-step output r_t of the preference attention layer's linear map, read at the action token of
step t: causal (it has seen s<=t, a<=t only), which is what PT relabels with at a window's last position. The
score is the masked mean of z_t = sum_i softmax_i(q_t . k_i) r_i, whose attention is bidirectional over the segment
and therefore not used per step.
"""

from __future__ import annotations

import torch
from torch import nn

from prefmoe.models.attention import SelfAttentionBlock, attend, attention_mask
from prefmoe.models.base import RewardModel, RewardOutput, register_model
from prefmoe.models.config import ModelConfig
from prefmoe.models.embedding import StepEmbedding
from prefmoe.models.router import masked_mean


@register_model("pt")
class PreferenceTransformer(RewardModel):
    """PT: GPT-2 over (s_1, a_1, ..., s_T, a_T), then the preference attention layer; score = masked mean z_t."""

    def __init__(self, config: ModelConfig, obs_dim: int, act_dim: int) -> None:
        super().__init__(config, obs_dim, act_dim)
        c = config
        self.embed = StepEmbedding(obs_dim, act_dim, c.width, c.max_timestep)
        self.embed_ln = nn.LayerNorm(c.width)  # as in PT and Decision Transformer, before the first block
        self.drop = nn.Dropout(c.dropout)
        self.blocks = nn.ModuleList(
            SelfAttentionBlock(c.width, c.heads, c.mlp_ratio * c.width, c.activation, c.dropout)
            for _ in range(c.pt_layers)
        )
        self.ln_f = nn.LayerNorm(c.width)
        self.pref = nn.Linear(c.width, 2 * c.width + 1)  # each output -> (q_t, k_t, r_t)

    def forward(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                mask: torch.Tensor) -> RewardOutput:
        self.check_inputs(observations, actions, timesteps, mask)
        b, t = mask.shape
        d = self.config.width
        xs, xa = self.embed(self.normalizer(observations), actions, timesteps)  # (B, T, d) each
        h = torch.stack([xs, xa], dim=2).reshape(b, 2 * t, d)  # (B, 2T, d): s_1, a_1, s_2, a_2, ...
        token_mask = mask.repeat_interleave(2, dim=1)  # (B, 2T)
        h = self.drop(self.embed_ln(h))
        causal = attention_mask(token_mask, causal=True)  # (B, 1, 2T, 2T)
        for block in self.blocks:
            h = block(h, causal)
        h = self.ln_f(h)[:, 1::2]  # (B, T, d): the action token of step t has seen s<=t, a<=t
        q, k, r = self.pref(h).split([d, d, 1], dim=-1)  # (B, T, d), (B, T, d), (B, T, 1)
        # z_t = sum_i softmax_i(q_t . k_i / sqrt(d)) r_i, single head, bidirectional over the real steps
        z = attend(q, k, r, heads=1, mask=attention_mask(mask, causal=False)).squeeze(-1)  # (B, T)
        rewards = r.squeeze(-1) * mask  # (B, T), 0 at padding
        score = masked_mean(z if self.config.weighted_sum else rewards, mask)  # (B,)
        return RewardOutput(rewards=rewards, score=score, aux_loss=rewards.new_zeros(()))


