"""The offline dataset as one device tensor, sampled in batches with an explicit torch.Generator."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch

from prefmoe.data.dataset import OfflineDataset

STD_EPS = 1e-3
"""Added to the observation std (CORL's value), so constant dimensions do not blow up."""


class Batch(NamedTuple):
    """Views of the sampled rows; with several members (TransitionBuffer.sample_members) every field has a leading
    member axis S."""

    obs_act: torch.Tensor  # (B, obs_dim + act_dim): the Q input, a view without a concatenation
    obs: torch.Tensor  # (B, obs_dim)
    actions: torch.Tensor  # (B, act_dim)
    rewards: torch.Tensor  # (B,)
    next_obs: torch.Tensor  # (B, obs_dim)
    dones: torch.Tensor  # (B,) 1.0 where the transition truly terminates (timeouts are not terminals)


def observation_stats(dataset: OfflineDataset, normalize: bool) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std + eps) of the dataset's observations, or (0, 1) without normalization."""
    if not normalize:
        return np.zeros(dataset.obs_dim, np.float32), np.ones(dataset.obs_dim, np.float32)
    obs = dataset.observations.astype(np.float64)
    return obs.mean(0).astype(np.float32), (obs.std(0) + STD_EPS).astype(np.float32)


class TransitionBuffer:
    """Rows [obs | action | reward | next_obs | done] of one (N, D) tensor: a batch is a single gather."""

    def __init__(self, data: torch.Tensor, obs_dim: int, act_dim: int) -> None:
        self.data = data  # (N, 2 obs_dim + act_dim + 2)
        self.obs_dim, self.act_dim = obs_dim, act_dim

    @classmethod
    def from_dataset(cls, dataset: OfflineDataset, rewards: np.ndarray, obs_mean: np.ndarray, obs_std: np.ndarray,
                     device: torch.device | str = "cpu") -> TransitionBuffer:
        """Normalized observations, the given (scaled) rewards, and done = terminals only."""
        obs = (dataset.observations - obs_mean) / obs_std
        next_obs = (dataset.next_observations - obs_mean) / obs_std
        data = np.concatenate(
            [obs, dataset.actions, np.asarray(rewards, np.float32)[:, None], next_obs,
             dataset.terminals.astype(np.float32)[:, None]], axis=1,
        ).astype(np.float32)
        return cls(torch.from_numpy(data).to(device), dataset.obs_dim, dataset.act_dim)

    def __len__(self) -> int:
        return int(self.data.shape[0])

    def sample(self, batch_size: int, generator: torch.Generator) -> Batch:
        """A uniform batch with replacement (indices from `generator` in one call)."""
        idx = torch.randint(len(self), (batch_size,), generator=generator, device=self.data.device)
        return self._split(self.data.index_select(0, idx))  # (B, D)

    def sample_members(self, batch_size: int, generators: Sequence[torch.Generator]) -> Batch:
        """One batch per generator, stacked: fields (S, B, ...); batch s is the one `sample(batch_size,
        generators[s])` would draw."""
        idx = torch.stack([torch.randint(len(self), (batch_size,), generator=g, device=self.data.device)
                           for g in generators])  # (S, B)
        return self._split(self.data.index_select(0, idx.view(-1)).view(*idx.shape, -1))  # (S, B, D)

    def all_rows(self) -> Batch:
        """Every transition in the dataset's order as one batch (to evaluate networks on the whole data)."""
        return self._split(self.data)

    def _split(self, rows: torch.Tensor) -> Batch:
        o, a = self.obs_dim, self.act_dim
        return Batch(
            obs_act=rows[..., : o + a],
            obs=rows[..., :o],
            actions=rows[..., o: o + a],
            rewards=rows[..., o + a],
            next_obs=rows[..., o + a + 1: 2 * o + a + 1],
            dones=rows[..., 2 * o + a + 1],
        )
