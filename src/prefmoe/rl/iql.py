"""Implicit Q-Learning (Kostrikov et al. 2022), as CORL's single-file PyTorch IQL.

One update, top to bottom (`IQLNetworks.forward` gives the losses, `IQL.update` steps them):
  1. V  <- expectile regression of V(s) toward min_i Q_target_i(s, a)         (expectile tau)
  2. Q  <- MSE of both Q_i(s, a) toward r + discount (1 - done) V(s')          (V(s') before step 1's update)
  3. Q_target <- Polyak average of Q                                           (rate `polyak`)
  4. actor <- advantage-weighted regression: -exp(beta (Q_target - V)) log pi(a | s), weights clipped
CORL runs these as three optimizer steps in sequence. No loss reads parameters that an earlier step of the same
update changed (V(s') and the advantages use V before its step, Q's target uses no Q), so one backward through
the sum of the three losses and one Adam step over three parameter groups (torch's fused Adam) give the same
update; tests/rl/test_iql.py checks it against CORL's three autograd steps.

The losses are written for one run. Several seeds of one cell, trained as one model (prefmoe.rl.multiseed), map
the same `IQLNetworks.forward` over a leading member axis with torch.func.vmap. `IQLConfig.compile` compiles the
losses (forward and backward) with torch.compile. The hand-written-gradient update this replaced measured 1.10x
the compiled one with torch's own Adam step (docs/performance.md), short of the 1.2x that would keep it.
"""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Callable
from typing import Any

import torch
from torch import nn

from prefmoe.rl.config import IQLConfig
from prefmoe.rl.networks import GaussianActor, TwinQ, ValueFunction
from prefmoe.rl.replay import Batch

TRAINED = ("q", "value", "actor")
"""The trained networks, in the order of the optimizer's parameter groups (the actor's learning rate decays)."""
NETWORKS = (*TRAINED, "q_target")

Losses = Callable[..., tuple[torch.Tensor, torch.Tensor]]
"""(batch) -> (the update's summed loss, its metrics), or with a leading member axis on both."""


def expectile_loss(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """mean |tau - 1(u < 0)| u^2 of u = target - prediction: tau > 0.5 weights under-estimates more."""
    return (torch.where(diff < 0, 1.0 - expectile, expectile) * diff.square()).mean()


def advantage_weights(adv: torch.Tensor, beta: float, max_weight: float) -> torch.Tensor:
    """exp(beta * adv) clipped at `max_weight` (no gradient flows into the critics)."""
    return torch.exp(beta * adv.detach()).clamp(max=max_weight)


def cosine_lr(base_lr: float, step: int, total: int) -> float:
    """CosineAnnealingLR(T_max=total, eta_min=0) in closed form: the learning rate of update `step` (0-based)."""
    return base_lr * 0.5 * (1.0 + math.cos(math.pi * min(step, total) / total))


def make_adam(groups: list[dict[str, Any]], lr: float) -> torch.optim.Adam:
    """torch's Adam with its fused kernel (one kernel for all parameters), foreach where fused is unsupported."""
    try:
        return torch.optim.Adam(groups, lr=lr, fused=True)
    except (RuntimeError, ValueError):
        return torch.optim.Adam(groups, lr=lr, foreach=True)


class IQLNetworks(nn.Module):
    """Twin Q, its target, V and the Gaussian actor of one run; `forward(batch)` is the update's loss."""

    def __init__(self, obs_dim: int, act_dim: int, config: IQLConfig, generator: torch.Generator) -> None:
        super().__init__()
        c = config
        self.actor = GaussianActor.for_config(obs_dim, act_dim, c, generator)
        self.q = TwinQ(obs_dim, act_dim, c.hidden_dim, c.n_hidden, generator)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.value = ValueFunction(obs_dim, c.hidden_dim, c.n_hidden, generator)
        self.discount, self.max_weight = c.discount, c.max_weight
        self.expectile, self.beta = c.expectile, c.beta  # (resolved from the task: prefmoe.rl.config.resolve_config)

    def advantages(self, batch: Batch) -> torch.Tensor:
        """(B,) A(s, a) = min_i Q_target_i(s, a) - V(s): the value's regression residual and the actor's advantage
        (gradient flows into V only)."""
        with torch.no_grad():
            target_q = self.q_target(batch.obs_act).amin(0)  # (B,)
        return target_q - self.value(batch.obs)

    def forward(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """(L_V + L_Q + L_pi, metrics (6,)) of a batch; the three losses touch disjoint parameters."""
        with torch.no_grad():
            next_v = self.value(batch.next_obs)  # (B,)
        # 1. value: expectile regression toward the target critic
        adv = self.advantages(batch)  # (B,)
        v_loss = expectile_loss(adv, float(self.expectile))  # type: ignore[arg-type]
        # 2. twin Q: MSE toward the TD target, averaged over both members
        td_target = batch.rewards + self.discount * (1.0 - batch.dones) * next_v  # (B,)
        q = self.q(batch.obs_act)  # (2, B)
        q_loss = (q - td_target).square().mean()
        # 4. actor: advantage-weighted log-likelihood of the data's actions
        weights = advantage_weights(adv, float(self.beta), self.max_weight)  # type: ignore[arg-type]  (B,)
        actor_loss = -(weights * self.actor.log_prob(batch.obs, batch.actions)).mean()
        metrics = torch.stack([v_loss, q_loss, actor_loss, q.mean(), adv.mean(), weights.mean()]).detach()
        return v_loss + q_loss + actor_loss, metrics


class Compiled:
    """torch.compile of the update's loss function after a one-time compilation (10-60 s on CPU), as one graph
    (forward and, through AOTAutograd, backward): a graph break is a failure, not a silent partial compile.
    If compiling fails (no C++ compiler, an unsupported op), it warns once and runs the function uncompiled from
    then on; `compiled_calls` counts the calls the compiled function served. The results equal the uncompiled
    function's within float tolerance, not bitwise."""

    def __init__(self, fn: Callable[..., Any]) -> None:
        self.fn = fn
        self._compiled: Callable[..., Any] | None = torch.compile(fn, fullgraph=True, dynamic=False)
        self.compiled_calls = 0
        self.failure: str | None = None
        """Why compiling failed (the exception, one line), or None."""

    def __call__(self, *args: Any) -> Any:
        if self._compiled is not None:
            try:
                out = self._compiled(*args)
            except Exception as err:  # any compiler failure; a real error raises again from the uncompiled call
                self.failure = f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"
                warnings.warn(f"IQL: torch.compile of the update failed ({self.failure}); training uncompiled",
                              stacklevel=2)
                self._compiled = None
            else:
                self.compiled_calls += 1
                return out
        return self.fn(*args)


def soft_update(target: list[torch.Tensor], source: list[torch.Tensor], polyak: float) -> None:
    """target <- (1 - polyak) target + polyak source, in place (CORL's soft_update)."""
    with torch.no_grad():
        for t, s in zip(target, source, strict=True):
            t.lerp_(s, polyak)


class IQL:
    """Twin Q, V and a Gaussian actor, trained with the update of the module docstring."""

    name = "iql"
    metric_names = ("losses/v", "losses/q", "losses/actor", "charts/q_mean", "charts/adv_mean", "charts/weight_mean")

    def __init__(self, obs_dim: int, act_dim: int, config: IQLConfig, generator: torch.Generator,
                 device: torch.device) -> None:
        self.config = c = config
        self.nets = IQLNetworks(obs_dim, act_dim, c, generator).to(device)
        self.actor, self.q, self.q_target, self.value = self.nets.actor, self.nets.q, self.nets.q_target, \
            self.nets.value
        self.optimizer = make_adam([{"params": list(self.network(name).parameters())} for name in TRAINED], c.lr)
        self._losses: Losses | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_losses": None}  # a copy compiles its own

    @property
    def losses(self) -> Losses:
        """The loss function the update runs: the networks' forward, compiled when the config asks for it."""
        if self._losses is None:
            self._losses = Compiled(self.nets) if self.config.compile else self.nets
        return self._losses

    def network(self, name: str) -> nn.Module:
        return {"q": self.q, "q_target": self.q_target, "value": self.value, "actor": self.actor}[name]

    def tensors(self) -> dict[str, torch.Tensor]:
        """Every parameter and buffer of the four networks under its state-dict name (`q.layers.0.weight`, ...,
        `actor.obs_mean`), the parameters as themselves (not copies)."""
        return {f"{name}.{key}": t for name in NETWORKS
                for key, t in self.network(name).state_dict(keep_vars=True).items()}

    def update(self, batch: Batch, step: int) -> torch.Tensor:
        """One IQL update from `batch` at update `step` (0-based); returns the metrics (len(metric_names),)."""
        c = self.config
        loss, metrics = self.losses(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.param_groups[2]["lr"] = cosine_lr(c.lr, step, c.steps)  # (load_state_dict replaces groups)
        self.optimizer.step()
        # 3. target critic (after Q's step, as in CORL)
        soft_update(list(self.q_target.parameters()), list(self.q.parameters()), c.polyak)
        return metrics

    def state_dict(self) -> dict[str, Any]:
        return {"actor": self.actor.state_dict(), "q": self.q.state_dict(), "q_target": self.q_target.state_dict(),
                "value": self.value.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.q.load_state_dict(state["q"])
        self.q_target.load_state_dict(state["q_target"])
        self.value.load_state_dict(state["value"])
        self.optimizer.load_state_dict(state["optimizer"])
