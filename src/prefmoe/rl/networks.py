"""IQL's networks: MLPs, a twin Q as one stacked (ensemble) MLP, a state value, a Gaussian actor.

Every initialization draws from an explicit torch.Generator (no global RNG); the distribution is PyTorch's
nn.Linear default, uniform(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weights and biases.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import nn

from prefmoe.errors import PrefMoEError
from prefmoe.models.layers import StackedLinear, mlp
from prefmoe.rl.config import IQLConfig


class TwinQ(nn.Module):
    """Two Q(s, a) MLPs computed together (one kernel per layer instead of two)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_dim: int, n_hidden: int, generator: torch.Generator,
                 n_members: int = 2) -> None:
        super().__init__()
        dims = [obs_dim + act_dim] + [hidden_dim] * n_hidden + [1]
        self.n_members = n_members
        # weight (E, in, out), bias (E, 1, out): the layout policy checkpoints (and their Adam moments) hold
        self.layers = nn.ModuleList(StackedLinear(n_members, a, b, layout="in_out", generator=generator)
                                    for a, b in zip(dims[:-1], dims[1:], strict=True))

    def forward(self, obs_act: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim + act_dim) -> (E, B): every member's Q of the concatenated state and action."""
        x = obs_act.unsqueeze(0).expand(self.n_members, -1, -1)  # (E, B, in)
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = torch.relu(x)
        return x.squeeze(-1)


class ValueFunction(nn.Module):
    def __init__(self, obs_dim: int, hidden_dim: int, n_hidden: int, generator: torch.Generator) -> None:
        super().__init__()
        self.net = mlp([obs_dim, *[hidden_dim] * n_hidden, 1], nn.ReLU, generator=generator)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim) -> (B,)"""
        return self.net(obs).squeeze(-1)


class GaussianActor(nn.Module):
    """N(tanh(MLP(s)), exp(log_std)): a state-independent log-std, clamped; acting uses the mean.

    The observation normalizer (dataset mean and std) lives here as buffers, so a saved actor is a complete
    policy; training feeds already-normalized observations to `log_prob`, acting feeds raw ones to `act`.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden_dim: int, n_hidden: int, generator: torch.Generator,
                 log_std_min: float = -20.0, log_std_max: float = 2.0) -> None:
        super().__init__()
        self.net = mlp([obs_dim, *[hidden_dim] * n_hidden, act_dim], nn.ReLU, nn.Tanh(), generator=generator)
        self.log_std = nn.Parameter(torch.zeros(act_dim))
        self.log_std_min, self.log_std_max = log_std_min, log_std_max
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))

    def mean(self, obs_normalized: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim) -> (B, act_dim)"""
        return self.net(obs_normalized)

    def log_prob(self, obs_normalized: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim), (B, act_dim) -> (B,): log N(actions; mean, std), summed over action dimensions."""
        return self.log_prob_at(self.mean(obs_normalized), actions)

    def log_prob_at(self, mean: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """(B, act_dim) means and actions -> (B,) log-likelihood under the clamped state-independent std."""
        log_std = self.log_std.clamp(self.log_std_min, self.log_std_max)  # (A,)
        z = (actions - mean) * torch.exp(-log_std)
        return (-0.5 * z.square() - log_std).sum(-1) - 0.5 * math.log(2 * math.pi) * actions.shape[-1]

    @classmethod
    def for_config(cls, obs_dim: int, act_dim: int, config: IQLConfig, generator: torch.Generator) -> GaussianActor:
        c = config
        return cls(obs_dim, act_dim, c.hidden_dim, c.n_hidden, generator, c.log_std_min, c.log_std_max)

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Raw observations (B, obs_dim) -> the policy mean (B, act_dim) in [-1, 1]."""
        return self.mean((obs - self.obs_mean) / self.obs_std)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
                ) -> tuple[np.ndarray, None]:
        """Stable-Baselines3's call, `action, _ = policy.predict(obs)`: the policy mean of one raw observation
        (obs_dim,) -> (act_dim,), or of a batch (B, obs_dim) -> (B, act_dim), numpy in and out, float32; no
        recurrent state. Only the deterministic action is offered (IQL's evaluations use the mean)."""
        if not deterministic:
            raise PrefMoEError("GaussianActor.predict: only deterministic=True (the policy mean) is offered")
        obs = np.asarray(observation, dtype=np.float32)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self.obs_mean.shape[0]:
            raise PrefMoEError(f"GaussianActor.predict: expected observations of shape ({self.obs_mean.shape[0]},) "
                               f"or (B, {self.obs_mean.shape[0]}), got {obs.shape}")
        batch = torch.as_tensor(obs, device=self.obs_mean.device)
        action = self.act(batch.unsqueeze(0) if obs.ndim == 1 else batch)
        return (action[0] if obs.ndim == 1 else action).cpu().numpy(), None

