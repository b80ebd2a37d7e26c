"""Behaviour cloning: IQL's Gaussian actor fit by maximum likelihood on the dataset actions (every weight 1)."""

from __future__ import annotations

from typing import Any

import torch

from prefmoe.rl.config import IQLConfig
from prefmoe.rl.iql import cosine_lr, make_adam
from prefmoe.rl.networks import GaussianActor
from prefmoe.rl.replay import Batch


class BehaviourCloning:
    """The same actor, optimizer and learning-rate schedule as IQL's; no critics, rewards unused."""

    name = "bc"
    metric_names = ("losses/actor", "charts/action_mse")

    def __init__(self, obs_dim: int, act_dim: int, config: IQLConfig, generator: torch.Generator,
                 device: torch.device) -> None:
        self.config = c = config
        self.actor = GaussianActor.for_config(obs_dim, act_dim, c, generator).to(device)
        self.optimizer = make_adam([{"params": list(self.actor.parameters())}], c.lr)

    def update(self, batch: Batch, step: int) -> torch.Tensor:
        """One maximum-likelihood step; returns (actor loss, MSE of the mean action against the data)."""
        mean = self.actor.mean(batch.obs)  # (B, A)
        loss = -self.actor.log_prob_at(mean, batch.actions).mean()
        self.optimizer.param_groups[0]["lr"] = cosine_lr(self.config.lr, step, self.config.steps)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return torch.stack([loss, (mean - batch.actions).square().mean()]).detach()

    def state_dict(self) -> dict[str, Any]:
        return {"actor": self.actor.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.optimizer.load_state_dict(state["optimizer"])
