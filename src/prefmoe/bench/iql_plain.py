"""CORL's IQL update as CORL writes it, the baseline the speed benchmark measures the project's IQL against.

Plain PyTorch, nothing fused: nn.Linear MLPs, two separate Q networks, three Adam optimizers with PyTorch's
default implementation, three backward passes (V, then Q and the Polyak update, then the actor and its cosine
schedule), and CORL's replay sampling (numpy indices, one gather per field). The update rule is the one of
prefmoe.rl.iql (tests/rl/test_iql.py checks that the fused update equals this sequence); only the speed differs.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from prefmoe.models.layers import mlp

EXP_ADV_MAX = 100.0
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


class PlainTwinQ(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden_dim: int, n_hidden: int) -> None:
        super().__init__()
        dims = [obs_dim + act_dim, *([hidden_dim] * n_hidden), 1]
        self.q1, self.q2 = mlp(dims, nn.ReLU), mlp(dims, nn.ReLU)

    def both(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sa = torch.cat([obs, act], 1)
        return self.q1(sa).squeeze(-1), self.q2(sa).squeeze(-1)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return torch.min(*self.both(obs, act))


class PlainIQL:
    """CORL's `ImplicitQLearning` with its networks and `ReplayBuffer.sample`, on an in-memory dataset."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_dim: int = 256, n_hidden: int = 2, lr: float = 3e-4,
                 discount: float = 0.99, polyak: float = 0.005, expectile: float = 0.7, beta: float = 3.0,
                 steps: int = 1_000_000) -> None:
        self.qf = PlainTwinQ(obs_dim, act_dim, hidden_dim, n_hidden)
        self.q_target = copy.deepcopy(self.qf).requires_grad_(False)
        self.vf = mlp([obs_dim, *([hidden_dim] * n_hidden), 1], nn.ReLU)
        self.actor = mlp([obs_dim, *([hidden_dim] * n_hidden), act_dim], nn.ReLU, nn.Tanh())
        self.log_std = nn.Parameter(torch.zeros(act_dim))
        self.q_optimizer = torch.optim.Adam(self.qf.parameters(), lr=lr)
        self.v_optimizer = torch.optim.Adam(self.vf.parameters(), lr=lr)
        self.actor_optimizer = torch.optim.Adam([*self.actor.parameters(), self.log_std], lr=lr)
        self.actor_lr_schedule = torch.optim.lr_scheduler.CosineAnnealingLR(self.actor_optimizer, steps)
        self.discount, self.polyak, self.expectile, self.beta = discount, polyak, expectile, beta

    def train(self, obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor, next_obs: torch.Tensor,
              dones: torch.Tensor) -> dict[str, float]:
        """One update on a batch; rewards and dones are (B, 1) as CORL's buffer returns them."""
        with torch.no_grad():
            next_v = self.vf(next_obs).squeeze(-1)
        # V
        with torch.no_grad():
            target_q = self.q_target(obs, actions)
        v = self.vf(obs).squeeze(-1)
        adv = target_q - v
        v_loss = torch.mean(torch.abs(self.expectile - (adv < 0).float()) * adv**2)
        self.v_optimizer.zero_grad()
        v_loss.backward()
        self.v_optimizer.step()
        # Q and its target
        targets = rewards.squeeze(-1) + (1.0 - dones.squeeze(-1).float()) * self.discount * next_v.detach()
        qs = self.qf.both(obs, actions)
        q_loss = sum(F.mse_loss(q, targets) for q in qs) / len(qs)
        self.q_optimizer.zero_grad()
        q_loss.backward()
        self.q_optimizer.step()
        for target_param, source_param in zip(self.q_target.parameters(), self.qf.parameters(), strict=True):
            target_param.data.copy_((1 - self.polyak) * target_param.data + self.polyak * source_param.data)
        # actor
        exp_adv = torch.exp(self.beta * adv.detach()).clamp(max=EXP_ADV_MAX)
        std = torch.exp(self.log_std.clamp(LOG_STD_MIN, LOG_STD_MAX))
        policy = torch.distributions.Normal(self.actor(obs), std)
        policy_loss = torch.mean(exp_adv * -policy.log_prob(actions).sum(-1))
        self.actor_optimizer.zero_grad()
        policy_loss.backward()
        self.actor_optimizer.step()
        self.actor_lr_schedule.step()
        return {"value_loss": v_loss.item(), "q_loss": q_loss.item(), "actor_loss": policy_loss.item()}


class PlainReplay:
    """CORL's `ReplayBuffer.sample`: uniform numpy indices, then one indexing per field."""

    def __init__(self, data: torch.Tensor, obs_dim: int, act_dim: int, seed: int = 0) -> None:
        o, a = obs_dim, act_dim
        self.obs, self.actions = data[:, :o].clone(), data[:, o: o + a].clone()
        self.rewards, self.next_obs = data[:, o + a: o + a + 1].clone(), data[:, o + a + 1: 2 * o + a + 1].clone()
        self.dones = data[:, 2 * o + a + 1:].clone()
        self.rng = np.random.default_rng(seed)

    def sample(self, batch_size: int) -> list[torch.Tensor]:
        idx = self.rng.integers(0, self.obs.shape[0], size=batch_size)
        return [self.obs[idx], self.actions[idx], self.rewards[idx], self.next_obs[idx], self.dones[idx]]
