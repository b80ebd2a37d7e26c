"""Implicit Q-Learning (Kostrikov et al. 2022), as CORL's single-file PyTorch IQL, in one fused update.

One update, top to bottom:
  1. V  <- expectile regression of V(s) toward min_i Q_target_i(s, a)         (expectile tau)
  2. Q  <- MSE of both Q_i(s, a) toward r + discount (1 - done) V(s')          (V(s') before step 1's update)
  3. Q_target <- Polyak average of Q                                           (rate `polyak`)
  4. actor <- advantage-weighted regression: -exp(beta (Q_target - V)) log pi(a | s), weights clipped
CORL runs these as three optimizer steps in sequence. No loss reads parameters that an earlier step of the same
update changed (V(s') and the advantages use V before its step, Q's target uses no Q), so one backward through
the sum of the three losses and one Adam step over three parameter groups give the same update with a third of
the optimizer and autograd overhead.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import torch

from prefmoe.rl.config import IQLConfig
from prefmoe.rl.networks import GaussianActor, TwinQ, ValueFunction
from prefmoe.rl.replay import Batch


def expectile_loss(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """mean |tau - 1(u < 0)| u^2 of u = target - prediction: tau > 0.5 weights under-estimates more."""
    weight = torch.where(diff < 0, 1.0 - expectile, expectile)
    return (weight * diff.square()).mean()


def advantage_weights(adv: torch.Tensor, beta: float, max_weight: float) -> torch.Tensor:
    """exp(beta * adv) clipped at `max_weight` (no gradient flows into the critics)."""
    return torch.exp(beta * adv.detach()).clamp(max=max_weight)


def cosine_lr(base_lr: float, step: int, total: int) -> float:
    """CosineAnnealingLR(T_max=total, eta_min=0) in closed form: the learning rate of update `step` (0-based)."""
    return base_lr * 0.5 * (1.0 + math.cos(math.pi * min(step, total) / total))


def make_adam(groups: list[dict[str, Any]], lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel (one kernel for all parameters), falling back to foreach where unsupported."""
    try:
        return torch.optim.Adam(groups, lr=lr, fused=True)
    except (RuntimeError, ValueError):
        return torch.optim.Adam(groups, lr=lr, foreach=True)


class IQL:
    """Twin Q, V and a Gaussian actor, trained with the update of the module docstring."""

    name = "iql"
    metric_names = ("losses/v", "losses/q", "losses/actor", "charts/q_mean", "charts/adv_mean", "charts/weight_mean")

    def __init__(self, obs_dim: int, act_dim: int, config: IQLConfig, generator: torch.Generator,
                 device: torch.device) -> None:
        self.config = c = config
        self.actor = GaussianActor.for_config(obs_dim, act_dim, c, generator).to(device)
        self.q = TwinQ(obs_dim, act_dim, c.hidden_dim, c.n_hidden, generator).to(device)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.value = ValueFunction(obs_dim, c.hidden_dim, c.n_hidden, generator).to(device)
        self.optimizer = make_adam(
            [{"params": list(self.q.parameters())}, {"params": list(self.value.parameters())},
             {"params": list(self.actor.parameters())}], c.lr)
        self._q_params = list(self.q.parameters())
        self._q_target_params = list(self.q_target.parameters())

    def update(self, batch: Batch, step: int) -> torch.Tensor:
        """One IQL update from `batch` at update `step` (0-based); returns the metrics (len(metric_names),)."""
        c = self.config
        with torch.no_grad():
            next_v = self.value(batch.next_obs)  # (B,)
            target_q = self.q_target(batch.obs_act).min(0).values  # (B,)

        # 1. value: expectile regression toward the target critic
        v = self.value(batch.obs)  # (B,)
        adv = target_q - v  # (B,)
        v_loss = expectile_loss(adv, c.expectile)  # type: ignore[arg-type]

        # 2. twin Q: one-step TD toward V(s'); done = true termination only
        td_target = batch.rewards + c.discount * (1.0 - batch.dones) * next_v  # (B,)
        q = self.q(batch.obs_act)  # (2, B)
        q_loss = (q - td_target).square().mean()  # = mean over both members of their MSE

        # 4. actor: advantage-weighted log-likelihood of the dataset actions
        weights = advantage_weights(adv, c.beta, c.max_weight)  # type: ignore[arg-type]
        actor_loss = -(weights * self.actor.log_prob(batch.obs, batch.actions)).mean()

        self.optimizer.param_groups[2]["lr"] = cosine_lr(c.lr, step, c.steps)  # (load_state_dict replaces groups)
        self.optimizer.zero_grad(set_to_none=True)
        (v_loss + q_loss + actor_loss).backward()
        self.optimizer.step()

        # 3. target critic (after Q's step, as in CORL)
        with torch.no_grad():
            torch._foreach_lerp_(self._q_target_params, self._q_params, c.polyak)
        return torch.stack([v_loss, q_loss, actor_loss, q.mean(), adv.mean(), weights.mean()]).detach()

    def state_dict(self) -> dict[str, Any]:
        return {"actor": self.actor.state_dict(), "q": self.q.state_dict(), "q_target": self.q_target.state_dict(),
                "value": self.value.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.q.load_state_dict(state["q"])
        self.q_target.load_state_dict(state["q_target"])
        self.value.load_state_dict(state["value"])
        self.optimizer.load_state_dict(state["optimizer"])
