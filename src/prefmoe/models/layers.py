"""The layers every network of the package is built from: a linear and a LayerNorm with a leading stack dimension
K, so K networks (PrefMoE's experts, RIME's ensemble members, IQL's twin Q) run as one batched matmul per layer
with no loop over them, and the MLP builder.

`linear(..., stack=None)` and `layer_norm(..., stack=None)` build the ordinary torch layer; with stack=K they build
the stacked one, whose member k is an ordinary layer with its own parameters.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

Layout = Literal["out_in", "in_out"]


class StackedLinear(nn.Module):
    """K independent affine maps: (K or 1, ..., in) -> (K, ..., out); an input shared by all K may come as (1, ...).

    Two ways to store the same maps, fixed by the checkpoints that hold them (model state and Adam moments):
    `out_in` (the default) keeps weight (K, out, in) and bias (K, out), nn.Linear's layout per member, so an ordinary
    layer's state loads into one member by `unsqueeze(0)` (PrefMoE's experts); `in_out` keeps weight (K, in, out)
    and bias (K, 1, out), the layout of the ensemble's and the twin Q's checkpoints.

    Initialization: nn.Linear's distribution U(-1/sqrt(in), 1/sqrt(in)) for weight then bias, drawn in the stored
    layout from `generator` (None: torch's global RNG).
    """

    def __init__(self, stack: int, in_features: int, out_features: int, layout: Layout = "out_in",
                 generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.layout, self.in_features = layout, in_features
        weight = (stack, out_features, in_features) if layout == "out_in" else (stack, in_features, out_features)
        self.weight = nn.Parameter(torch.empty(weight))
        self.bias = nn.Parameter(torch.empty((stack, out_features) if layout == "out_in" else (stack, 1, out_features)))
        bound = 1.0 / math.sqrt(in_features)
        with torch.no_grad():
            self.weight.uniform_(-bound, bound, generator=generator)
            self.bias.uniform_(-bound, bound, generator=generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        k = self.weight.shape[0]
        x = x.expand(k, *x.shape[1:])  # a shared (1, ..., in) input feeds every member
        flat = x.reshape(k, -1, x.shape[-1])  # (K, N, in)
        if self.layout == "out_in":
            y = torch.baddbmm(self.bias.unsqueeze(1), flat, self.weight.transpose(1, 2))  # (K, N, out)
        else:
            y = torch.baddbmm(self.bias, flat, self.weight)  # (K, N, out)
        return y.view(*x.shape[:-1], y.shape[-1])


class StackedLayerNorm(nn.Module):
    """K LayerNorms over the last dim, each with its own affine: (K, ..., d) -> (K, ..., d).

    An input shared by all members may come as (1, ..., d): it is normalized once and broadcast to the K affines.
    """

    def __init__(self, stack: int, width: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(stack, width))
        self.bias = nn.Parameter(torch.zeros(stack, width))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = (self.weight.shape[0],) + (1,) * (x.ndim - 2) + (x.shape[-1],)  # (K, 1, ..., 1, d)
        normed = F.layer_norm(x, x.shape[-1:], eps=self.eps)
        return torch.addcmul(self.bias.view(shape), normed, self.weight.view(shape))  # one pass for the affine


def linear(in_features: int, out_features: int, stack: int | None = None) -> nn.Module:
    """nn.Linear, or with stack=K a StackedLinear of K members in nn.Linear's layout."""
    return nn.Linear(in_features, out_features) if stack is None else StackedLinear(stack, in_features, out_features)


def layer_norm(width: int, stack: int | None = None) -> nn.Module:
    return nn.LayerNorm(width) if stack is None else StackedLayerNorm(stack, width)


def mlp(widths: Sequence[int], activation: Callable[[], nn.Module], out_act: nn.Module | None = None,
        stack: int | None = None, generator: torch.Generator | None = None) -> nn.Sequential:
    """Linear layers between consecutive `widths` with `activation()` after each but the last (then `out_act`).

    The linears are `linear(..., stack)`, initialized as torch initializes them (its global RNG); a `generator`
    then redraws every weight and bias from nn.Linear's distribution in layer order, so the network depends on the
    generator alone (the global RNG still advances as for the first draw).
    """
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
        layers.append(linear(a, b, stack))
        if i < len(widths) - 2:
            layers.append(activation())
    if out_act is not None:
        layers.append(out_act)
    if generator is not None:
        with torch.no_grad():
            for layer in layers:
                if isinstance(layer, nn.Linear | StackedLinear):
                    bound = 1.0 / math.sqrt(layer.in_features)
                    layer.weight.uniform_(-bound, bound, generator=generator)
                    layer.bias.uniform_(-bound, bound, generator=generator)
    return nn.Sequential(*layers)
