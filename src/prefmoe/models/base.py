"""The interface every reward model implements, and the registry that builds them by name."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import nn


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
    """

    markovian: ClassVar[bool] = False  # True when r_t depends on (s_t, a_t) only (relabel per transition)


ModelFactory = Callable[..., RewardModel]
MODELS: dict[str, ModelFactory] = {}


def register_model(name: str) -> Callable[[ModelFactory], ModelFactory]:
    def deco(factory: ModelFactory) -> ModelFactory:
        MODELS[name] = factory
        return factory

    return deco
