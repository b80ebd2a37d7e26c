from __future__ import annotations

import numpy as np
import torch

from prefmoe.data.dataset import OfflineDataset
from prefmoe.rl.bc import BehaviourCloning
from prefmoe.rl.config import IQLConfig
from prefmoe.rl.replay import TransitionBuffer, observation_stats


def test_behaviour_cloning_fits_the_behaviour_actions() -> None:
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(2000, 4)).astype(np.float32)
    actions = np.tanh(obs @ rng.normal(size=(4, 2))).astype(np.float32)  # a deterministic behaviour policy
    n = obs.shape[0]
    ds = OfflineDataset(obs, actions, np.zeros(n, np.float32), obs, np.zeros(n, bool),
                        np.arange(n) % 100 == 99)
    buffer = TransitionBuffer.from_dataset(ds, ds.rewards, *observation_stats(ds, True))
    config = IQLConfig(algo="bc", steps=400, batch_size=128, hidden_dim=64, lr=3e-3, device="cpu")
    bc = BehaviourCloning(4, 2, config, torch.Generator().manual_seed(0), torch.device("cpu"))
    gen = torch.Generator().manual_seed(1)
    history = [bc.update(buffer.sample(128, gen), step) for step in range(config.steps)]
    first, last = history[0][1].item(), torch.stack(history[-20:])[:, 1].mean().item()
    assert last < 0.1 * first
    assert last < 0.02
    mse = (bc.actor.act(torch.from_numpy(obs)) - torch.from_numpy(actions)).square().mean().item()
    assert mse < 0.02
