"""A small real-environment dataset: random Hopper-v5 transitions, so runs can be evaluated in the tests."""

from __future__ import annotations

from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import pytest
import torch

from prefmoe.data.dataset import OfflineDataset


def hopper_random_dataset(n_steps: int = 1500, seed: int = 0) -> OfflineDataset:
    env = gym.make("Hopper-v5")
    rng = np.random.default_rng(seed)
    cols: dict[str, list] = {k: [] for k in ("observations", "actions", "rewards", "next_observations",
                                            "terminals", "timeouts")}
    obs, _ = env.reset(seed=seed)
    episode = 0
    for t in range(n_steps):
        action = rng.uniform(-1, 1, size=3).astype(np.float32)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        last = t == n_steps - 1
        for key, value in zip(cols, (obs, action, reward, next_obs, terminated, truncated or last), strict=True):
            cols[key].append(value)
        obs = next_obs
        if terminated or truncated:
            episode += 1
            obs, _ = env.reset(seed=seed + episode)
    env.close()
    arrays = {k: np.asarray(v, dtype=np.float32 if k not in ("terminals", "timeouts") else bool)
              for k, v in cols.items()}
    return OfflineDataset(**arrays, metadata={"task": "hopper-medium-replay", "env_id": "Hopper-v5"},
                          source="hopper-random")


@pytest.fixture(scope="session")
def hopper_dataset() -> OfflineDataset:
    return hopper_random_dataset()


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    # The test machines' 2 cores are shared; two intra-op threads then spin against each other (10x slower).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
