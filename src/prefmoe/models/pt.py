"""Preference Transformer (Kim et al. 2023): a causal transformer over interleaved state/action tokens, then the
preference attention layer.

`rewards` is the per-step output r_t of the preference attention layer's linear map, read at the action token of
step t: causal (it has seen s<=t, a<=t only), which is what PT relabels with at a window's last position. The
score is the masked mean of z_t = sum_i softmax_i(q_t . k_i) r_i, whose attention is bidirectional over the segment
and therefore not used per step.
"""

from __future__ import annotations

from typing import ClassVar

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

    default_readout: ClassVar[str] = "last"
    """PT's own best readout, where every other sequence model takes `window`: over 9 matched (task, seed) runs of
    the readout sweep it scored 16.0 points above `window` (95% interval +3.2 to +34.0; docs/results/readout-cpu/)."""

    def __init__(self, config: ModelConfig, obs_dim: int, act_dim: int) -> None:
        super().__init__(config, obs_dim, act_dim)
        c = config
        self.embed = StepEmbedding(obs_dim, act_dim, c.width, c.max_timestep)
        self.embed_ln = nn.LayerNorm(c.width)  # as in PT and Decision Transformer, before the first block
        self.drop = nn.Dropout(c.dropout)
        self.blocks = nn.ModuleList(
            SelfAttentionBlock(c.width, c.heads, c.mlp_ratio * c.width, c.activation, c.dropout, c.attn_dropout)
            for _ in range(c.pt_layers)
        )
        self.ln_f = nn.LayerNorm(c.width)
        self.pref = nn.Linear(c.width, 2 * c.width + 1)  # each output -> (q_t, k_t, r_t)

    def _tokens(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                mask: torch.Tensor, last_only: bool = False) -> torch.Tensor:
        """(B, 2T, d) final token states (s_1, a_1, ..., s_T, a_T); with last_only (B, 1, d): a_T's only."""
        self.check_inputs(observations, actions, timesteps, mask)
        b, t = mask.shape
        xs, xa = self.embed(self.normalizer(observations), actions, timesteps)  # (B, T, d) each
        h = torch.stack([xs, xa], dim=2).reshape(b, 2 * t, self.config.width)  # (B, 2T, d): s_1, a_1, s_2, ...
        token_mask = mask.repeat_interleave(2, dim=1)  # (B, 2T)
        h = self.drop(self.embed_ln(h))
        causal = attention_mask(token_mask, causal=True)  # (B, 1, 2T, 2T)
        for i, block in enumerate(self.blocks):
            h = block(h, causal, last_only=last_only and i == len(self.blocks) - 1)
        return self.ln_f(h)

    def last_step_rewards(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                          mask: torch.Tensor) -> torch.Tensor:
        """(B,) r at the last step, equal to forward's: the last block computes only the a_T token."""
        h = self._tokens(observations, actions, timesteps, mask, last_only=True)  # (B, 1, d)
        return self.pref(h)[:, -1, -1] * mask[:, -1]  # (B,): the r output of pref

    def forward(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                mask: torch.Tensor) -> RewardOutput:
        d = self.config.width
        h = self._tokens(observations, actions, timesteps, mask)[:, 1::2]  # (B, T, d): a_t has seen s<=t, a<=t
        q, k, r = self.pref(h).split([d, d, 1], dim=-1)  # (B, T, d), (B, T, d), (B, T, 1)
        # z_t = sum_i softmax_i(q_t . k_i / sqrt(d)) r_i, single head, bidirectional over the real steps
        z = attend(q, k, r, heads=1, mask=attention_mask(mask, causal=False)).squeeze(-1)  # (B, T)
        rewards = r.squeeze(-1) * mask  # (B, T), 0 at padding
        score = masked_mean(z if self.config.weighted_sum else rewards, mask)  # (B,)
        return RewardOutput(rewards=rewards, score=score, aux_loss=rewards.new_zeros(()))


