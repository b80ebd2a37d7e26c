"""Observation normalization fitted on the offline dataset and stored with the model (buffers in the state dict)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import torch
from torch import nn

from prefmoe.errors import PrefMoEError


class ObservationNormalizer(nn.Module):
    """obs -> (obs - mean) / std, per dimension; identity until `fit` is called.

    A dimension that is constant in the data gets std 1 so it maps to 0 instead of blowing up.
    """

    def __init__(self, obs_dim: int, min_std: float = 1e-6) -> None:
        super().__init__()
        self.min_std = min_std
        self.register_buffer("mean", torch.zeros(obs_dim))
        self.register_buffer("std", torch.ones(obs_dim))

    def fit(self, observations: torch.Tensor | np.ndarray, chunk: int = 65536) -> None:
        """Mean and std per dimension, accumulated in float64 over row chunks (memory stays O(chunk))."""
        obs = observations.detach().cpu().numpy() if isinstance(observations, torch.Tensor) else observations
        obs = np.asarray(obs)
        obs = obs.reshape(-1, obs.shape[-1]) if obs.ndim >= 2 else obs
        if obs.ndim != 2 or obs.shape[-1] != self.mean.numel() or obs.shape[0] == 0:
            raise PrefMoEError(
                f"ObservationNormalizer: expected observations (N, {self.mean.numel()}) with N > 0, "
                f"got {tuple(obs.shape)}"
            )
        n = obs.shape[0]

        def chunks() -> Iterator[np.ndarray]:
            return (obs[i : i + chunk].astype(np.float64) for i in range(0, n, chunk))

        mean = sum(c.sum(axis=0) for c in chunks()) / n
        if not np.isfinite(mean).all():
            raise PrefMoEError("ObservationNormalizer: observations contain NaN or inf")
        std = np.sqrt(sum(((c - mean) ** 2).sum(axis=0) for c in chunks()) / n)  # two passes: no cancellation
        std = np.where(std < self.min_std, 1.0, std)
        self.mean.copy_(torch.from_numpy(mean).to(self.mean))
        self.std.copy_(torch.from_numpy(std).to(self.std))

    def forward(self, observations: torch.Tensor) -> torch.Tensor:  # (B, T, obs_dim) -> (B, T, obs_dim)
        return (observations - self.mean) / self.std
