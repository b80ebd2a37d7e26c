"""IQL's update with hand-written gradients, an opt-in (`IQLConfig.hand_gradients`) kept because it measured at
least 1.2x the updates/s of the compiled autograd reference in the same run (docs/performance.md).

It computes the update of prefmoe.rl.iql without autograd: the forward passes keep the layer inputs, the
gradients of the three losses are written by hand (each loss's derivative in a comment next to it) and
back-propagated through the MLPs by `stack_backward`, straight into the parameters' `.grad` tensors, which the
optimizer step then reads. It is written for S members stacked along a leading axis, so the same code trains one
run (S = 1, views of IQL's networks) and several seeds as one model (prefmoe.rl.multiseed). tests/rl/test_iql.py
checks it against the autograd reference.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol

import torch
from torch import nn

from prefmoe.rl.config import IQLConfig
from prefmoe.rl.networks import GaussianActor, TwinQ
from prefmoe.rl.replay import Batch

TRAINED = ("q", "value", "actor")
NETWORKS = (*TRAINED, "q_target")


class Members(Protocol):
    """The structure of the stacked members: an IQL (one member of the stack)."""

    actor: GaussianActor

    def network(self, name: str) -> nn.Module: ...


def expectile_weight(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """|tau - 1(u < 0)| of u = target - prediction."""
    return torch.where(diff < 0, 1.0 - expectile, expectile)


class Dense(NamedTuple):
    """A linear layer of E members as views of a stacked weight and bias (and of their gradients): y = x W + b.

    `weight` is (E, in, out), or (E, out, in) when `transposed` (nn.Linear's layout), so both layouts multiply
    without a copy; `bias` is (E, 1, out). The gradients are written into `weight_grad` and `bias_grad`.
    """

    weight: torch.Tensor
    bias: torch.Tensor
    weight_grad: torch.Tensor | None
    bias_grad: torch.Tensor | None
    transposed: bool

    @classmethod
    def of(cls, weight: torch.Tensor, bias: torch.Tensor, grads: tuple[torch.Tensor, torch.Tensor] | None,
           transposed: bool) -> Dense:
        """Views of a weight (E, in, out) or, `transposed`, (E, out, in), and a bias with E * out elements."""
        n_members = weight.shape[0]
        out_dim = weight.shape[1] if transposed else weight.shape[2]
        weight_grad, bias_grad = grads if grads is not None else (None, None)
        if not transposed and out_dim == 1:
            # (E, in, 1) is (E, 1, in) in memory; in that form the batched matmuls take their fast path (6x here)
            transposed = True
            weight = weight.view(n_members, 1, -1)
            weight_grad = None if weight_grad is None else weight_grad.view(n_members, 1, -1)
        bias = bias.view(n_members, 1, out_dim)
        bias_grad = None if bias_grad is None else bias_grad.view(n_members, 1, out_dim)
        return cls(weight, bias, weight_grad, bias_grad, transposed)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(E, B, in) -> (E, B, out)"""
        return torch.baddbmm(self.bias, x, self.weight.mT if self.transposed else self.weight)

    def backward(self, x: torch.Tensor, grad: torch.Tensor, input_grad: bool) -> torch.Tensor | None:
        """Write dL/dW and dL/db of the input x (E, B, in) and dL/dy (E, B, out); return dL/dx if `input_grad`."""
        if self.transposed:
            torch.bmm(grad.mT, x, out=self.weight_grad)
        else:
            torch.bmm(x.mT, grad, out=self.weight_grad)
        torch.sum(grad, 1, keepdim=True, out=self.bias_grad)
        if not input_grad:
            return None
        if self.transposed and self.weight.shape[1] == 1:
            return grad * self.weight  # (E, B, 1) x (E, 1, in): an outer product, 4x faster as a broadcast
        return torch.bmm(grad, self.weight if self.transposed else self.weight.mT)


def stack_forward(layers: list[Dense], x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """An MLP of E members (ReLU between layers, none after the last): (E, B, in) -> (E, B, out), and the input
    of every layer (what `stack_backward` needs)."""
    inputs = [x]
    for layer in layers[:-1]:
        x = layer.forward(x).relu_()
        inputs.append(x)
    return layers[-1].forward(x), inputs


def stack_backward(layers: list[Dense], inputs: list[torch.Tensor], grad: torch.Tensor) -> None:
    """Write every layer's parameter gradients from dL/d(output) (E, B', out), for the first B' rows of the
    forward's batch (the rest were a gradient-free part of the same forward); no gradient into the input."""
    rows = grad.shape[1]
    for i in range(len(layers) - 1, -1, -1):
        x = inputs[i][:, :rows]
        input_grad = layers[i].backward(x, grad, input_grad=i > 0)
        if input_grad is not None:
            # ReLU' as autograd computes it (masked_fill_ and where with a bool mask are 20x slower on CPU)
            grad = torch.ops.aten.threshold_backward(input_grad, x, 0.0)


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
    gradient and returns the metrics (S, 6) of prefmoe.rl.iql.IQL.metric_names; the optimizer step and the target
    update are the caller's.
    """

    def __init__(self, template: Members, tensors: dict[str, torch.Tensor], grads: dict[str, torch.Tensor],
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
        weights = torch.exp(beta * adv).clamp_(max=c.max_weight)  # (S, B): exp(beta u), clipped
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


