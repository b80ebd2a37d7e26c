"""A tiny model config and untrained models for the relabel tests."""

from __future__ import annotations

import numpy as np
import torch

from prefmoe.data.dataset import OfflineDataset
from prefmoe.models.base import RewardModel
from prefmoe.models.config import ModelConfig
from prefmoe.models.registry import build_model

TINY = ModelConfig(width=16, heads=2, intra_layers=1, inter_layers=1, pt_layers=1, dropout=0.0, experts=3,
                   router_dim=8, max_timestep=6, mr_hidden=16, mr_layers=2)
H = 6  # the relabel window of the tests (TINY's max_timestep)


def tiny_model(name: str, ds: OfflineDataset) -> RewardModel:
    """Untrained model `name` of TINY size, normalizer fitted on `ds`, in eval mode."""
    torch.manual_seed(0)
    net = build_model(name, TINY, ds.obs_dim, ds.act_dim)
    net.fit_normalizer(ds.observations)
    return net.eval()


def hand_window(ds: OfflineDataset, t: int, horizon: int) -> tuple[torch.Tensor, ...]:
    """The causal window ending at transition t, built by hand: the last `horizon` steps of its episode up to t,
    left-padded (mask 0, timestep 0), real steps at timesteps 1..n -> (observations, actions, timesteps, mask)."""
    episode = int(np.searchsorted(ds.episode_starts, t, side="right")) - 1
    lo = max(int(ds.episode_starts[episode]), t - horizon + 1)
    n = t - lo + 1
    obs = torch.zeros(1, horizon, ds.obs_dim)
    act = torch.zeros(1, horizon, ds.act_dim)
    obs[0, horizon - n:] = torch.from_numpy(ds.observations[lo : t + 1])
    act[0, horizon - n:] = torch.from_numpy(ds.actions[lo : t + 1])
    mask = torch.zeros(1, horizon, dtype=torch.bool)
    mask[0, horizon - n:] = True
    timesteps = torch.zeros(1, horizon, dtype=torch.long)
    timesteps[0, horizon - n:] = torch.arange(1, n + 1)
    return obs, act, timesteps, mask
