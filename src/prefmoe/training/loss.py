"""The Bradley-Terry preference loss with soft targets (a reward model's default objective, `preference_loss`, is
defined with the model interface in prefmoe.models.base)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from prefmoe.models.base import pair_logits, preference_loss

__all__ = ["bradley_terry_loss", "pair_logits", "preference_loss"]


def bradley_terry_loss(score: torch.Tensor, labels: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    """Cross-entropy of P[second preferred] = sigmoid(rho_1 - rho_0) against soft targets (a tie is 0.5/0.5).

    `score` is (2B,) with the first segments then the second segments; `labels` (B,) in [0, 1], 1 = second.
    binary_cross_entropy_with_logits is the log-sum-exp form, finite for any score gap.
    """
    return F.binary_cross_entropy_with_logits(pair_logits(score), labels.to(score.dtype), reduction=reduction)
