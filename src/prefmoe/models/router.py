"""PrefMoE's trajectory-level router g(sigma), the fixed uniform gate of the control, and the load-balance loss."""

from __future__ import annotations

import torch
from torch import nn


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over the real steps: x (B, T, ...) and mask (B, T) -> (B, ...); an all-padding row gives 0."""
    m = mask.to(x.dtype).view(*mask.shape, *(1,) * (x.ndim - 2))
    return (x * m).sum(dim=1) / m.sum(dim=1).clamp_min(1.0)


class Router(nn.Module):
    """g(sigma) = softmax(W2 ReLU(W1 c + b1) + b2), c = LayerNorm(W_c mean_t(x~S_t + x~A_t)) (Eqs. 5-6).

    Evaluated once per segment (or relabeling window); the mean runs over its real steps only.
    """

    def __init__(self, width: int, router_dim: int, experts: int) -> None:
        super().__init__()
        self.w_c = nn.Linear(width, router_dim, bias=False)
        self.ln = nn.LayerNorm(router_dim)
        self.mlp = nn.Sequential(nn.Linear(router_dim, router_dim), nn.ReLU(), nn.Linear(router_dim, experts))

    def forward(self, xs: torch.Tensor, xa: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        # xs, xa (B, T, d); mask (B, T)
        c = self.ln(self.w_c(masked_mean(xs + xa, mask)))  # (B, d_r)  Eq. 5
        return self.mlp(c).softmax(dim=-1)  # (B, K)  Eq. 6


class UniformGate(nn.Module):
    """g = 1/K for every segment: the prefmoe-uniform control (capacity of K experts, no routing)."""

    def __init__(self, experts: int) -> None:
        super().__init__()
        self.experts = experts

    def forward(self, xs: torch.Tensor, xa: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return xs.new_full((xs.shape[0], self.experts), 1.0 / self.experts)  # (B, K)


def balance_loss(gates: torch.Tensor) -> torch.Tensor:
    """L_bal = sum_k (mean_B g_k - 1/K)^2 over the segments of the batch (Eq. 12); gates (B, K) -> ()."""
    k = gates.shape[-1]
    return ((gates.mean(dim=0) - 1.0 / k) ** 2).sum()
