"""Token embeddings of the sequence models: a linear map per modality plus a learned timestep embedding."""

from __future__ import annotations

import torch
from torch import nn


class StepEmbedding(nn.Module):
    """x^S = f^S_e(s) + E_t and x^A = f^A_e(a) + E_t (PrefMoE Eqs. 3-4; PT embeds its tokens the same way).

    E is a learned embedding of the timestep within the segment, 1..max_timestep; timestep 0 marks padding and
    embeds to zero.
    """

    def __init__(self, obs_dim: int, act_dim: int, width: int, max_timestep: int) -> None:
        super().__init__()
        self.state = nn.Linear(obs_dim, width)
        self.action = nn.Linear(act_dim, width)
        self.timestep = nn.Embedding(max_timestep + 1, width, padding_idx=0)

    def forward(self, observations: torch.Tensor, actions: torch.Tensor,
                timesteps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        e = self.timestep(timesteps)  # (B, T, d), shared by both streams
        return self.state(observations) + e, self.action(actions) + e  # (B, T, d) each
