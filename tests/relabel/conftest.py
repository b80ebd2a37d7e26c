from __future__ import annotations

import pytest
import torch

from prefmoe.data.dataset import OfflineDataset
from tests.conftest import make_dataset


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def data() -> OfflineDataset:
    """Episodes of 11 steps: shorter windows at each episode's start, full 6-step windows after."""
    return make_dataset(n_episodes=4, length=11, obs_dim=5, act_dim=2, seed=1)
