"""MR: the Markovian reward model r(s, a), an MLP scoring each step on its own (PEBBLE / B-Pref, Uni-RLHF)."""

from __future__ import annotations

import torch
from torch import nn

from prefmoe.models.base import RewardModel, RewardOutput, register_model
from prefmoe.models.config import ModelConfig
from prefmoe.models.layers import mlp


def reward_mlp(in_dim: int, hidden: int, layers: int) -> nn.Sequential:
    """`layers` hidden layers of `hidden` units with LeakyReLU, then a tanh scalar: r in (-1, 1)."""
    return mlp([in_dim, *[hidden] * layers, 1], nn.LeakyReLU, nn.Tanh())


@register_model("mr")
class MR(RewardModel):
    """r_t = tanh(MLP(s_t, a_t)); segment score rho = sum_t r_t over the real steps."""

    markovian = True

    def __init__(self, config: ModelConfig, obs_dim: int, act_dim: int) -> None:
        super().__init__(config, obs_dim, act_dim)
        self.mlp = reward_mlp(obs_dim + act_dim, config.mr_hidden, config.mr_layers)

    def forward(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                mask: torch.Tensor) -> RewardOutput:
        self.check_inputs(observations, actions, timesteps, mask)
        x = torch.cat([self.normalizer(observations), actions], dim=-1)  # (B, T, obs_dim + act_dim)
        rewards = self.mlp(x).squeeze(-1) * mask  # (B, T), 0 at padding
        return RewardOutput(rewards=rewards, score=rewards.sum(dim=1), aux_loss=rewards.new_zeros(()))
