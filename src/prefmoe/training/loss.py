"""The Bradley-Terry preference loss with soft targets."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from prefmoe.models.base import RewardOutput, pair_logits

__all__ = ["bradley_terry_loss", "pair_logits", "preference_loss"]


def bradley_terry_loss(score: torch.Tensor, labels: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    """Cross-entropy of P[second preferred] = sigmoid(rho_1 - rho_0) against soft targets (a tie is 0.5/0.5).

    `score` is (2B,) with the first segments then the second segments; `labels` (B,) in [0, 1], 1 = second.
    binary_cross_entropy_with_logits is the log-sum-exp form, finite for any score gap.
    """
    return F.binary_cross_entropy_with_logits(pair_logits(score), labels.to(score.dtype), reduction=reduction)


def preference_loss(output: RewardOutput, labels: torch.Tensor, logits: torch.Tensor | None = None) -> torch.Tensor:
    """The training objective of a single reward model: BT loss plus the model's own auxiliary term.

    `logits` (B,), the model's `pair_logits` where its likelihood is not sigmoid(rho_1 - rho_0) (a mixture of
    Bradley-Terry experts); soft-target cross-entropy on them is -[y log P + (1 - y) log(1 - P)] for P = sigmoid.
    """
    if logits is None:
        return bradley_terry_loss(output.score, labels) + output.aux_loss
    return F.binary_cross_entropy_with_logits(logits, labels.to(logits.dtype)) + output.aux_loss
