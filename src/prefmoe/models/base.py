"""The interface every reward model implements, and the registry that builds them by name."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import torch
from torch import nn

from prefmoe.errors import PrefMoEError
from prefmoe.models.normalizer import ObservationNormalizer

if TYPE_CHECKING:
    from prefmoe.models.config import ModelConfig


@dataclass
class RewardOutput:
    rewards: torch.Tensor  # (B, T) per-step reward r_t, 0 at padded steps
    score: torch.Tensor  # (B,) segment score rho (sum or mean of per-step outputs, per the model)
    aux_loss: torch.Tensor  # () added to the Bradley-Terry loss (lambda * L_bal for PrefMoE, else 0)
    gates: torch.Tensor | None = None  # (B, K) routing weights g(sigma), PrefMoE only


class RewardModel(nn.Module):
    """A reward model over segments.

    forward(observations (B, T, obs_dim) raw, actions (B, T, act_dim), timesteps (B, T) long in 1..T with 0 for
    padding, mask (B, T) bool True at real steps) -> RewardOutput. A preference pair is scored by one forward
    over the 2B segments of the batch (first segments then second segments).

    Observations are normalized inside the model by `self.normalizer` (fitted on the dataset with
    `fit_normalizer`, stored as buffers so it is part of the state dict and of every checkpoint).
    """

    markovian: ClassVar[bool] = False  # True when r_t depends on (s_t, a_t) only (relabel per transition)

    def __init__(self, config: ModelConfig, obs_dim: int, act_dim: int) -> None:
        super().__init__()
        self.config = config
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.normalizer = ObservationNormalizer(obs_dim)

    def fit_normalizer(self, observations: torch.Tensor | object) -> None:
        """Fit the observation normalizer on the dataset's observations (N, obs_dim)."""
        self.normalizer.fit(observations)

    def check_inputs(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                     mask: torch.Tensor) -> None:
        """Shape checks only (no device sync): a dataset of the wrong task, or windows longer than the timestep
        embedding, fail here with a readable message."""
        if observations.ndim != 3 or observations.shape[-1] != self.obs_dim:
            raise PrefMoEError(
                f"{type(self).__name__}: observations must be (B, T, {self.obs_dim}), got {tuple(observations.shape)}"
            )
        if actions.ndim != 3 or actions.shape[-1] != self.act_dim:
            raise PrefMoEError(
                f"{type(self).__name__}: actions must be (B, T, {self.act_dim}), got {tuple(actions.shape)}"
            )
        bt = observations.shape[:2]
        if not self.markovian and bt[1] > self.config.max_timestep:
            raise PrefMoEError(
                f"{type(self).__name__}: segments of {bt[1]} steps exceed max_timestep = {self.config.max_timestep} "
                "of the model's timestep embedding (use a shorter segment or window, or a larger max_timestep)"
            )
        if actions.shape[:2] != bt or timesteps.shape != bt or mask.shape != bt:
            raise PrefMoEError(
                f"{type(self).__name__}: observations {tuple(observations.shape)}, actions {tuple(actions.shape)}, "
                f"timesteps {tuple(timesteps.shape)} and mask {tuple(mask.shape)} disagree on (B, T)"
            )

    def last_step_rewards(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                          mask: torch.Tensor) -> torch.Tensor:
        """(B,) the per-step reward at each window's last position: what relabeling assigns to a transition.

        Exact for causal windows: the output at position t depends on steps <= t only (for PrefMoE also on the
        window's gates g, which the router computes once over the window's real steps).
        """
        return self(observations, actions, timesteps, mask).rewards[:, -1]

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


ModelFactory = Callable[["ModelConfig", int, int], RewardModel]  # factory(config, obs_dim, act_dim)
MODELS: dict[str, ModelFactory] = {}


def register_model(name: str) -> Callable[[ModelFactory], ModelFactory]:
    """Register a factory(config, obs_dim, act_dim) -> RewardModel (a RewardModel subclass is one) under `name`."""

    def deco(factory: ModelFactory) -> ModelFactory:
        MODELS[name] = factory
        return factory

    return deco
