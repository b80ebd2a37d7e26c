"""A tiny model config and untrained models for the relabel tests."""

from __future__ import annotations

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
