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

The update runs without autograd (`IQLStep`): the forward passes keep the layer inputs, and the gradients of the
three losses are written by hand (each loss's derivative in a comment next to it) and back-propagated through
the MLPs by `prefmoe.rl.networks.stack_backward`, straight into the parameters' `.grad` tensors, which the one
fused Adam step then reads. It is written for S members stacked along a leading axis, so the same code trains
one run (S = 1, views of this module's networks) and several seeds as one batched model (prefmoe.rl.multiseed);
tests/rl/test_iql.py checks it against CORL's three autograd steps.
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
from prefmoe.rl.networks import Dense, GaussianActor, TwinQ, ValueFunction, stack_backward, stack_forward
from prefmoe.rl.replay import Batch

TRAINED = ("q", "value", "actor")
"""The trained networks, in the order of the optimizer's parameter groups (the actor's learning rate decays)."""
NETWORKS = (*TRAINED, "q_target")


def expectile_weight(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """|tau - 1(u < 0)| of u = target - prediction."""
    return torch.where(diff < 0, 1.0 - expectile, expectile)


def expectile_loss(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """mean |tau - 1(u < 0)| u^2 of u = target - prediction: tau > 0.5 weights under-estimates more."""
    return (expectile_weight(diff, expectile) * diff.square()).mean()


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


def linear_layers(name: str, module: nn.Module) -> list[tuple[str, bool]]:
    """(parameter-name prefix, nn.Linear layout?) of each layer of a TwinQ, ValueFunction or GaussianActor."""
    if isinstance(module, TwinQ):
        return [(f"{name}.layers.{i}", False) for i in range(len(module.layers))]
    net = module.net  # type: ignore[union-attr]
    return [(f"{name}.net.{i}", True) for i, layer in enumerate(net) if isinstance(layer, nn.Linear)]


def stacked_layers(layout: list[tuple[str, bool]], tensors: dict[str, torch.Tensor],
                   grads: dict[str, torch.Tensor] | None) -> list[Dense]:
    """Dense views of the layers in `layout`, from tensors (S, *the parameter's shape) (and gradients alike)."""
    layers = []
    for prefix, transposed in layout:
        w, b = tensors[f"{prefix}.weight"], tensors[f"{prefix}.bias"]
        g = None if grads is None else (grads[f"{prefix}.weight"].view(-1, *w.shape[-2:]), grads[f"{prefix}.bias"])
        layers.append(Dense.of(w.view(-1, *w.shape[-2:]), b, g, transposed))
    return layers


class IQLStep:
    """The forward passes and hand-written gradients of one update of S stacked members, without autograd.

    Called with a batch whose fields have a leading member axis (S, B, ...), it writes every trained parameter's
    gradient and returns the metrics (S, len(IQL.metric_names)); the optimizer step and the target update are
    the caller's.
    """

    def __init__(self, template: IQL, tensors: dict[str, torch.Tensor], grads: dict[str, torch.Tensor],
                 config: IQLConfig) -> None:
        """`tensors`: every tensor of S members under IQL.tensors' names, each (S, *the member's shape);
        `grads`: the trained parameters' gradients alike; `template`: an IQL of the members' structure."""
        self.config = config
        self.layers = {name: stacked_layers(linear_layers(name, template.network(name)), tensors,
                                            grads if name in TRAINED else None)
                       for name in NETWORKS}
        self.log_std = tensors["actor.log_std"].unsqueeze(1)  # (S, 1, A)
        self.log_std_grad = grads["actor.log_std"].unsqueeze(1)
        self.log_std_range = template.actor.log_std_min, template.actor.log_std_max

    @torch.no_grad()
    def __call__(self, batch: Batch) -> torch.Tensor:
        c, layers = self.config, self.layers
        tau, beta = float(c.expectile), float(c.beta)  # type: ignore[arg-type]
        n_members, batch_size = batch.rewards.shape
        obs_act = batch.obs_act.unsqueeze(1).expand(-1, 2, -1, -1).reshape(2 * n_members, batch_size, -1)
        target_q = stack_forward(layers["q_target"], obs_act)[0].view(n_members, 2, batch_size).amin(1)  # (S, B)

        # 1. value: L_V = mean tau_w u^2, u = min_i Q_target_i - V  =>  dL_V/dV = -2 tau_w u / B
        v_both, v_inputs = stack_forward(layers["value"], torch.cat([batch.obs, batch.next_obs], 1))  # (S, 2B, 1)
        v, next_v = v_both[:, :batch_size, 0], v_both[:, batch_size:, 0]  # (S, B) each; V(s') is gradient-free
        adv = target_q - v  # (S, B)
        tau_w = expectile_weight(adv, tau)
        v_loss = (tau_w * adv.square()).mean(1)
        stack_backward(layers["value"], v_inputs, (tau_w * adv).mul_(-2.0 / batch_size).unsqueeze(-1))

        # 2. twin Q: L_Q = mean over both members of (Q_i - y)^2, y = r + discount (1 - done) V(s')
        #    =>  dL_Q/dQ_i = 2 (Q_i - y) / (2 B)
        q, q_inputs = stack_forward(layers["q"], obs_act)  # (2S, B, 1)
        td_target = batch.rewards + c.discount * (1.0 - batch.dones) * next_v  # (S, B)
        q_err = q.view(n_members, 2, batch_size) - td_target.unsqueeze(1)  # (S, 2, B)
        q_loss = q_err.square().mean((1, 2))
        stack_backward(layers["q"], q_inputs, q_err.view(2 * n_members, batch_size, 1) / batch_size)

        # 4. actor: L_pi = -mean w log N(a; tanh(f(s)), sigma), w = min(exp(beta u), max_weight), sigma = exp(l)
        #    with z = (a - mu) / sigma:  d log N / d mu = z / sigma,  d log N / d l = z^2 - 1 (l inside its clamp)
        pre_mean, actor_inputs = stack_forward(layers["actor"], batch.obs)  # (S, B, A)
        mean = pre_mean.tanh()
        weights = advantage_weights(adv, beta, c.max_weight)  # (S, B)
        log_std = self.log_std.clamp(*self.log_std_range)  # (S, 1, A)
        inv_std = torch.exp(-log_std)
        z = (batch.actions - mean) * inv_std  # (S, B, A)
        log_prob = (-0.5 * z.square() - log_std).sum(-1) - 0.5 * math.log(2 * math.pi) * z.shape[-1]
        actor_loss = -(weights * log_prob).mean(1)
        neg_w = (weights * (-1.0 / batch_size)).unsqueeze(-1)  # (S, B, 1): dL_pi / d log N
        inside = (self.log_std >= self.log_std_range[0]) & (self.log_std <= self.log_std_range[1])
        torch.sum((z.square() - 1.0).mul_(neg_w), 1, keepdim=True, out=self.log_std_grad)
        self.log_std_grad.mul_(inside)
        stack_backward(layers["actor"], actor_inputs, (z * inv_std).mul_(neg_w).mul_(1.0 - mean.square()))  # tanh'

        return torch.stack([v_loss, q_loss, actor_loss, q.view(n_members, -1).mean(1), adv.mean(1),
                            weights.mean(1)], 1)


class CompiledStep:
    """torch.compile of an IQLStep: inductor fuses its elementwise work (9-15% more updates/s measured at
    the reference size) after a one-time compilation (10-60 s on CPU). If a call fails, it warns and runs the step
    uncompiled from then on (a real error then raises from the uncompiled step). The results equal the
    uncompiled step's within float tolerance, not bitwise."""

    def __init__(self, step: IQLStep) -> None:
        self.step = step
        self._compiled: Callable[[Batch], torch.Tensor] | None = torch.compile(step, dynamic=False)

    def __call__(self, batch: Batch) -> torch.Tensor:
        if self._compiled is not None:
            try:
                return self._compiled(batch)
            except Exception as err:  # any compiler failure: no C++ compiler, an unsupported op, ...
                warnings.warn(f"IQL: torch.compile of the update failed ({type(err).__name__}: {err}); "
                              "training uncompiled", stacklevel=2)
                self._compiled = None
        return self.step(batch)


class AdamStep:
    """`optimizer.step()` of a fused torch Adam, as one kernel call per distinct learning rate instead of per group.

    At IQL's sizes torch's step spends most of its time on per-group Python bookkeeping (0.5 ms of a 10 ms
    update); this makes the call torch makes (`_foreach_add_` of the steps, then `_fused_adam_`) with the same
    arguments, so the result is bit-identical, over the groups that share their hyperparameters. The first step
    (before Adam has state), a non-fused optimizer or options the call does not cover go through
    `optimizer.step()`; so does a step after a merged group's learning rate changed (then the plan is redone).
    `_fused_adam_` is a private torch op: where a torch build lacks it or refuses the call (another signature), the
    step is undone and every later step goes through `optimizer.step()`.
    """

    def __init__(self, optimizer: torch.optim.Adam) -> None:
        self.optimizer = optimizer
        self._calls: list[tuple[list[int], list[list[torch.Tensor]]]] | None = None
        self.fast = hasattr(torch, "_fused_adam_") and hasattr(torch, "_foreach_add_")
        """False once the private op is missing or refused: plain `optimizer.step()` from then on."""

    def reset(self) -> None:
        """Forget the state tensors (the optimizer's load_state_dict replaces them)."""
        self._calls = None

    def _plan(self) -> list[tuple[list[int], list[list[torch.Tensor]]]] | None:
        opt, groups = self.optimizer, self.optimizer.param_groups
        covered = all(g["fused"] and not any(g.get(k) for k in ("amsgrad", "maximize", "capturable", "differentiable",
                                                                 "weight_decay", "decoupled_weight_decay"))
                      for g in groups)
        if not covered or any(p.grad is None or "step" not in opt.state.get(p, {})
                              for g in groups for p in g["params"]):
            return None
        calls: dict[tuple[Any, ...], tuple[list[int], list[list[torch.Tensor]]]] = {}
        for i, g in enumerate(groups):
            indices, tensors = calls.setdefault((g["betas"], g["eps"], g["lr"]), ([], [[], [], [], [], []]))
            indices.append(i)
            for p in g["params"]:
                state = opt.state[p]
                for column, t in zip(tensors, (p, p.grad, state["exp_avg"], state["exp_avg_sq"], state["step"]),
                                     strict=True):
                    column.append(t)
        return list(calls.values())

    def step(self) -> None:
        groups = self.optimizer.param_groups
        if self._calls is not None and any(groups[i]["lr"] != groups[ix[0]]["lr"] for ix, _ in self._calls
                                           for i in ix[1:]):
            self._calls = None
        if self._calls is None:
            self.optimizer.step()
            self._calls = self._plan() if self.fast else None
            return
        for k, (indices, (params, grads, exp_avgs, exp_avg_sqs, steps)) in enumerate(self._calls):
            g = groups[indices[0]]
            beta1, beta2 = g["betas"]
            torch._foreach_add_(steps, 1)
            try:
                torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, [], steps, amsgrad=False, lr=g["lr"],
                                   beta1=beta1, beta2=beta2, weight_decay=0.0, eps=g["eps"], maximize=False,
                                   grad_scale=None, found_inf=None)
            except (TypeError, RuntimeError):
                if k:  # an earlier call of this step went through: this torch takes the call, the error is real
                    raise
                torch._foreach_add_(steps, -1)
                self.fast, self._calls = False, None
                self.optimizer.step()
                return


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
        self.optimizer = make_adam([{"params": list(self.network(name).parameters())} for name in TRAINED], c.lr)
        self._q_params = list(self.q.parameters())
        self._q_target_params = list(self.q_target.parameters())
        self._step: IQLStep | CompiledStep | None = None
        self._adam = AdamStep(self.optimizer)

    def __getstate__(self) -> dict[str, Any]:
        # views of the networks and of the optimizer's state: a copy builds its own
        return {**self.__dict__, "_step": None, "_adam": AdamStep(self.optimizer)}

    def _build_step(self) -> IQLStep | CompiledStep:
        with torch.no_grad():
            tensors = self.tensors()
            for p in tensors.values():
                if p.requires_grad and p.grad is None:
                    p.grad = torch.zeros_like(p)  # written by IQLStep in place, read by the optimizer
            step = IQLStep(self, {k: p.unsqueeze(0) for k, p in tensors.items()},
                           {k: p.grad.unsqueeze(0) for k, p in tensors.items() if p.grad is not None}, self.config)
        return CompiledStep(step) if self.config.compile else step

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
        if self._step is None or self._q_params[0].grad is None:  # (new, copied, or its gradients were cleared)
            self._step = self._build_step()
            self._adam.reset()
        metrics = self._step(Batch(*(field.unsqueeze(0) for field in batch)))
        self.optimizer.param_groups[2]["lr"] = cosine_lr(c.lr, step, c.steps)  # (load_state_dict replaces groups)
        self._adam.step()
        # 3. target critic (after Q's step, as in CORL)
        with torch.no_grad():
            torch._foreach_lerp_(self._q_target_params, self._q_params, c.polyak)
        return metrics[0]

    def state_dict(self) -> dict[str, Any]:
        return {"actor": self.actor.state_dict(), "q": self.q.state_dict(), "q_target": self.q_target.state_dict(),
                "value": self.value.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.q.load_state_dict(state["q"])
        self.q_target.load_state_dict(state["q_target"])
        self.value.load_state_dict(state["value"])
        self.optimizer.load_state_dict(state["optimizer"])
        self._adam.reset()
