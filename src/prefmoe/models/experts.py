"""Layers with a leading expert dimension K, so K expert networks run as one batched matmul (no loop over experts).

`linear(..., experts=None)` and `layer_norm(..., experts=None)` build the ordinary torch layer; with experts=K they
build the stacked version, whose parameters have the ordinary layout with K in front. An ordinary layer's state
therefore loads into one expert by `unsqueeze(0)`.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class ExpertLinear(nn.Module):
    """K independent affine maps: (K or 1, ..., in) -> (K, ..., out); weight (K, out, in), nn.Linear's per expert."""

    def __init__(self, experts: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(experts, out_features, in_features))
        self.bias = nn.Parameter(torch.empty(experts, out_features))
        bound = 1.0 / math.sqrt(in_features)  # the distribution of nn.Linear's default init, for each expert
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        k, out = self.weight.shape[:2]
        x = x.expand(k, *x.shape[1:])  # a shared (1, ..., in) input feeds every expert
        flat = x.reshape(k, -1, x.shape[-1])  # (K, N, in)
        y = torch.baddbmm(self.bias.unsqueeze(1), flat, self.weight.transpose(1, 2))  # (K, N, out)
        return y.view(*x.shape[:-1], out)


class ExpertLayerNorm(nn.Module):
    """K LayerNorms over the last dim, each with its own affine: (K, ..., d) -> (K, ..., d).

    An input shared by all experts may come as (1, ..., d): it is normalized once and broadcast to the K affines.
    """

    def __init__(self, experts: int, width: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(experts, width))
        self.bias = nn.Parameter(torch.zeros(experts, width))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = (self.weight.shape[0],) + (1,) * (x.ndim - 2) + (x.shape[-1],)  # (K, 1, ..., 1, d)
        normed = F.layer_norm(x, x.shape[-1:], eps=self.eps)
        return torch.addcmul(self.bias.view(shape), normed, self.weight.view(shape))  # one pass for the affine


def linear(in_features: int, out_features: int, experts: int | None = None) -> nn.Module:
    return nn.Linear(in_features, out_features) if experts is None else ExpertLinear(experts, in_features, out_features)


def layer_norm(width: int, experts: int | None = None) -> nn.Module:
    return nn.LayerNorm(width) if experts is None else ExpertLayerNorm(experts, width)
