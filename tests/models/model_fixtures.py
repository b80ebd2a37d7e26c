"""A tiny config and random segment batches for the model tests."""

from __future__ import annotations

import torch

from prefmoe.models.config import ModelConfig

OBS_DIM, ACT_DIM = 5, 2
TINY = ModelConfig(width=16, heads=2, intra_layers=1, inter_layers=2, pt_layers=2, dropout=0.0, experts=3,
                   router_dim=8, max_timestep=8, mr_hidden=16, mr_layers=2)


def segments(batch: int = 4, length: int = 8, seed: int = 0,
             pad_left: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(observations, actions, timesteps, mask): random segments, the first `pad_left` steps padded (zeros, t=0)."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(batch, length, OBS_DIM, generator=g)
    act = torch.rand(batch, length, ACT_DIM, generator=g) * 2 - 1
    mask = torch.ones(batch, length, dtype=torch.bool)
    mask[:, :pad_left] = False
    obs[~mask] = 0.0
    act[~mask] = 0.0
    timesteps = mask.long().cumsum(dim=1) * mask
    return obs, act, timesteps, mask


