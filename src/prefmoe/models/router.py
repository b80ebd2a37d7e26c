"""PrefMoE's trajectory-level router g(sigma), the fixed uniform gate of the control, and the load-balance losses."""

from __future__ import annotations

import torch
from torch import nn

from prefmoe.models.layers import mlp


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over the real steps: x (B, T, ...) and mask (B, T) -> (B, ...); an all-padding row gives 0."""
    m = mask.to(x.dtype).view(*mask.shape, *(1,) * (x.ndim - 2))
    return (x * m).sum(dim=1) / m.sum(dim=1).clamp_min(1.0)


def masked_std(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Standard deviation over the real steps: x (B, T, F) and mask (B, T) -> (B, F); 0 for one step or none."""
    centred = x - masked_mean(x, mask).unsqueeze(1)  # (B, T, F)
    return masked_mean(centred.square(), mask).clamp_min(0.0).sqrt()


class Router(nn.Module):
    """g(sigma) = softmax((W2 ReLU(W1 c + b1) + b2) / tau), c = LayerNorm(W_c u(sigma)) (Eqs. 5-6).

    u(sigma) = mean_t(x_S_t + x_A_t) over the real steps (the paper, `summary="mean"`), or with
    `summary="stats"` the concatenated per-feature mean and std over the real steps of both streams (then the
    streams may have different widths and `width` is 2 (d_S + d_A)). Evaluated once per segment (or relabeling
    window). `temperature` tau = 1 and `noise` 0 are the paper's router; noise (std, on the logits) is drawn only
    in training mode.
    """

    def __init__(self, width: int, router_dim: int, experts: int, temperature: float = 1.0, noise: float = 0.0,
                 summary: str = "mean") -> None:
        super().__init__()
        self.temperature, self.noise, self.summary = temperature, noise, summary
        self.w_c = nn.Linear(width, router_dim, bias=False)
        self.ln = nn.LayerNorm(router_dim)
        self.mlp = mlp([router_dim, router_dim, experts], nn.ReLU)

    def context(self, xs: torch.Tensor, xa: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """c(sigma) (B, d_r) from the streams xs (B, T, d_S), xa (B, T, d_A) and mask (B, T)  (Eq. 5)."""
        if self.summary == "mean":
            u = masked_mean(xs + xa, mask)  # (B, d)
        else:
            x = torch.cat([xs, xa], dim=-1)  # (B, T, d_S + d_A)
            u = torch.cat([masked_mean(x, mask), masked_std(x, mask)], dim=-1)  # (B, 2 (d_S + d_A))
        return self.ln(self.w_c(u))

    def gates(self, c: torch.Tensor) -> torch.Tensor:
        """g (B, K) from the context c (B, d_r)  (Eq. 6)."""
        logits = self.mlp(c)  # (B, K)
        if self.training and self.noise > 0:
            logits = logits + self.noise * torch.randn_like(logits)
        if self.temperature != 1.0:
            logits = logits / self.temperature
        return logits.softmax(dim=-1)

    def forward(self, xs: torch.Tensor, xa: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.gates(self.context(xs, xa, mask))  # (B, K)


class UniformGate(nn.Module):
    """g = 1/K for every segment: the prefmoe-uniform control (capacity of K experts, no routing).

    Its context is empty (B, 0): nothing about the segment reaches the gate.
    """

    def __init__(self, experts: int) -> None:
        super().__init__()
        self.experts = experts

    def context(self, xs: torch.Tensor, xa: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return xs.new_zeros((xs.shape[0], 0))  # (B, 0)

    def gates(self, c: torch.Tensor) -> torch.Tensor:
        return c.new_full((c.shape[0], self.experts), 1.0 / self.experts)  # (B, K)

    def forward(self, xs: torch.Tensor, xa: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.gates(self.context(xs, xa, mask))


def balance_loss(gates: torch.Tensor) -> torch.Tensor:
    """L_bal = sum_k (mean_B g_k - 1/K)^2 over the segments of the batch (Eq. 12); gates (B, K) -> ()."""
    k = gates.shape[-1]
    return ((gates.mean(dim=0) - 1.0 / k) ** 2).sum()


def switch_balance_loss(gates: torch.Tensor) -> torch.Tensor:
    """K sum_k f_k P_k (Switch Transformer): f_k the share of segments whose argmax is k (no gradient), P_k the
    mean gate; 1 when both are uniform, K when every segment goes to one expert with weight 1. gates (B, K) -> ()."""
    k = gates.shape[-1]
    f = torch.nn.functional.one_hot(gates.argmax(dim=-1), k).to(gates.dtype).mean(dim=0)  # (K,)
    return k * (f * gates.mean(dim=0)).sum()


def gate_entropy(gates: torch.Tensor) -> torch.Tensor:
    """mean_i H(g_i) in nats over the segments of the batch; gates (B, K) -> ()."""
    return -(gates * gates.clamp_min(1e-12).log()).sum(dim=-1).mean()


BALANCE_LOSSES = {"squared": balance_loss, "switch": switch_balance_loss}
