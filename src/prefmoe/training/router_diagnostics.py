"""Why a router does or does not route: what reaches it, how sharp its gates are, and how much its experts differ.

With soft gates g = softmax(l) and rho = sum_k g_k rho_k, the loss reaches the router's logits as
dL/dl_k = dL/drho * g_k (rho_k - rho): when the experts compute the same function (rho_k = rho for every k), no
gradient reaches the router whatever its input, and near-uniform gates train the experts alike (a symmetric
fixed point). The numbers here measure each link of that chain on a set of segments:

- `context_spread`: sqrt(mean_i ||c_i - mean c||^2) / mean_i ||c_i|| of the router's context vectors (0 when every
  segment gives the same c; None for a context of width 0, the uniform gate's).
- `gate_entropy` mean_i H(g_i) and `mean_gate_entropy` H(mean_i g_i), in nats (their difference is the routing
  mutual information).
- `expert_correlation`: the mean over expert pairs k < l of the Pearson correlation of rho_k and rho_l over the
  segments (1 when the experts are one function up to scale and offset).
- `expert_spread`: mean_i sqrt(sum_k g_ik (rho_ik - rho_i)^2) / std_i(rho_i), the gate-weighted spread of the
  experts' scores around the mixture's on each segment, relative to how much the mixture's score varies across
  segments: the factor by which the router's gradient differs from zero.
- `gradient_norms`: the gradient norm of each of a model's `gradient_groups` (router, experts, backbone), whose
  squares sum to the square of `total`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from prefmoe.models.base import RewardModel
from prefmoe.training.batches import SegmentBank
from prefmoe.training.loss import preference_loss
from prefmoe.training.routing import entropy


def context_spread(contexts: np.ndarray) -> float | None:
    """Across-segment spread of the context vectors (N, d) relative to their mean norm; None if undefined."""
    c = np.asarray(contexts, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] == 0 or c.shape[0] < 2:
        return None
    norm = float(np.linalg.norm(c, axis=1).mean())
    if norm == 0.0:
        return None
    spread = float(np.sqrt(np.mean(np.sum((c - c.mean(axis=0)) ** 2, axis=1))))
    return spread / norm


def expert_correlation(scores: np.ndarray) -> float | None:
    """Mean pairwise Pearson correlation of the experts' scores (N, K) over the N segments; None for K < 2, fewer
    than 2 segments, or when an expert's score is constant."""
    s = np.asarray(scores, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] < 2 or s.shape[0] < 2 or np.any(s.std(axis=0) == 0):
        return None
    r = np.corrcoef(s, rowvar=False)  # (K, K)
    return float(r[np.triu_indices(s.shape[1], k=1)].mean())


def expert_spread(scores: np.ndarray, gates: np.ndarray) -> float | None:
    """Gate-weighted spread of the experts' scores (N, K) around the mixture's, relative to the mixture's spread
    across segments; gates (N, K). None when the mixture's score is constant."""
    s, g = np.asarray(scores, dtype=np.float64), np.asarray(gates, dtype=np.float64)
    mix = (g * s).sum(axis=1)  # (N,)
    across = float(mix.std())
    if s.shape[0] < 2 or across == 0.0:
        return None
    within = np.sqrt((g * (s - mix[:, None]) ** 2).sum(axis=1))  # (N,)
    return float(within.mean()) / across


def router_diagnostics(gates: np.ndarray, contexts: np.ndarray | None = None,
                       expert_scores: np.ndarray | None = None) -> dict[str, float | None]:
    """The module docstring's numbers for N segments: gates (N, K), contexts (N, d_r), expert_scores (N, K)."""
    g = np.asarray(gates, dtype=np.float64)
    out: dict[str, float | None] = {
        "gate_entropy": float(entropy(g).mean()),
        "mean_gate_entropy": float(entropy(g.mean(axis=0))),
        "context_spread": None if contexts is None else context_spread(contexts),
        "expert_correlation": None, "expert_spread": None,
    }
    if expert_scores is not None:
        out["expert_correlation"] = expert_correlation(expert_scores)
        out["expert_spread"] = expert_spread(expert_scores, g)
    return out


def gradient_norms(groups: dict[str, list[torch.nn.Parameter]]) -> dict[str, float]:
    """The L2 norm of the current gradients of each named group and of all of them (`total`); a parameter
    without a gradient counts as 0."""
    out: dict[str, float] = {}
    total = 0.0
    for name, params in groups.items():
        sq = sum(float(p.grad.detach().float().square().sum()) for p in params if p.grad is not None)
        out[name] = math.sqrt(sq)
        total += sq
    out["total"] = math.sqrt(total)
    return out


def evaluation_gradient_norms(model: RewardModel, bank: SegmentBank, labels: torch.Tensor,
                              batch_size: int = 512) -> dict[str, float] | None:
    """`gradient_norms` of the model's `gradient_groups` for the mean training objective (pair likelihood plus aux
    loss) over all pairs of `bank` with `labels`, in eval mode (no dropout); the gradients are cleared after.
    None for a model without gradient groups."""
    groups = model.gradient_groups()
    if not groups:
        return None
    was_training = model.training
    model.eval()
    model.zero_grad(set_to_none=True)
    n = labels.shape[0]
    try:
        with torch.enable_grad():
            for i in range(0, n, batch_size):
                rows = torch.arange(i, min(i + batch_size, n))
                b = bank.pairs(rows)
                out = model(b.observations, b.actions, b.timesteps, b.mask)
                y = labels[rows].to(out.score.device).float()
                loss = preference_loss(out, y, model.pair_logits(out, b.annotators))
                (loss * rows.shape[0] / n).backward()
        return gradient_norms(groups)
    finally:
        model.zero_grad(set_to_none=True)
        model.train(was_training)


def with_ratio(norms: dict[str, Any]) -> dict[str, Any]:
    """`norms` plus `router_to_experts`, the router's gradient norm over the experts' (None where undefined)."""
    router, experts = norms.get("router"), norms.get("experts")
    ratio = router / experts if router is not None and experts else None
    return {**norms, "router_to_experts": ratio}
