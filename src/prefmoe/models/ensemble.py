"""An ensemble of M Markovian reward MLPs r_m(s, a) evaluated as one batched computation (RIME, Cheng et al. 2024).

Every member is MR's network (hidden layers of `mr_hidden` units, LeakyReLU, tanh output); their weights are
stacked along a leading member axis so all M run in one batched matmul per layer instead of a Python loop.
Relabeling and evaluation see the ensemble mean; training sums the members' own Bradley-Terry losses.

Each member its own shuffle (RIME's code draws one permutation per member): `shuffles` asks the trainer for M
permutations per epoch, and `forward_blocks` scores the M resulting mini-batches in one pass, member m on block m
only, at the cost of one shared-batch forward. A trainer that draws a single permutation calls `forward`, and the
members then share each mini-batch (their diversity comes from their initialization alone).

`mr-ensemble` is the control (all pairs, no filter). `rime` is the same network whose training set is chosen each
epoch by the denoising discriminator of `prefmoe.training.rime` (attached through `label_filter`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from prefmoe.models.base import RewardModel, RewardOutput, register_model
from prefmoe.models.config import ModelConfig
from prefmoe.models.layers import StackedLinear

ENSEMBLE_SIZE = 3  # RIME's M


@dataclass
class EnsembleOutput(RewardOutput):
    member_rewards: torch.Tensor | None = None  # (M, B, T) per-member per-step rewards, 0 at padding
    member_scores: torch.Tensor | None = None  # (M, B) per-member segment scores R_m = sum_t r_m,t
    blocks: bool = False  # from forward_blocks: member m scored its own block of pairs


class MREnsemble(RewardModel):
    """M members r_m(s, a); r_t = mean_m r_m,t and rho = sum_t r_t = mean_m R_m (what relabeling uses)."""

    markovian = True
    train_defaults: ClassVar[dict[str, Any]] = {"lr": 3e-4, "weight_decay": 0.0, "min_lr_ratio": 1.0,
                                                  "warmup_fraction": 0.3}
    """RIME's optimizer: Adam (AdamW with no decay is Adam) at a constant 3e-4 after a linear warm-up from 0 over
    `warmup_fraction` of the epochs (3,000 of 10,000 in the paper's offline setting)."""

    def __init__(self, config: ModelConfig, obs_dim: int, act_dim: int, members: int = ENSEMBLE_SIZE) -> None:
        super().__init__(config, obs_dim, act_dim)
        self.members = members
        widths = [obs_dim + act_dim] + [config.mr_hidden] * config.mr_layers
        # weight (M, in, out), bias (M, 1, out): the layout the ensemble's checkpoints hold
        self.hidden = nn.ModuleList(StackedLinear(members, a, b, layout="in_out")
                                    for a, b in zip(widths[:-1], widths[1:], strict=True))
        self.head = StackedLinear(members, widths[-1], 1, layout="in_out")

    @property
    def shuffles(self) -> int:
        """Independent shuffles the trainer should draw per epoch: one per member (RIME's per-member batches)."""
        return self.members

    def member_step_rewards(self, x: torch.Tensor) -> torch.Tensor:
        """(M, N) r_m of (normalized obs, action) rows x: (1, N, d) for every member on the same rows, or
        (M, N, d) for member m on its own rows x[m]."""
        h = x.expand(self.members, -1, -1)  # a view when x is shared: no copy per member
        for layer in self.hidden:
            h = F.leaky_relu(layer(h))  # (M, N, H)
        return torch.tanh(self.head(h)).squeeze(-1)

    def forward(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                mask: torch.Tensor) -> EnsembleOutput:
        """Every member on every segment; rewards and score are the member means."""
        self.check_inputs(observations, actions, timesteps, mask)
        b, t = observations.shape[:2]
        x = torch.cat([self.normalizer(observations), actions], dim=-1).reshape(1, b * t, -1)  # (1, B*T, d)
        member_rewards = self.member_step_rewards(x).reshape(self.members, b, t) * mask  # (M, B, T)
        member_scores = member_rewards.sum(dim=2)  # (M, B)
        rewards = member_rewards.mean(dim=0)  # (B, T)
        return EnsembleOutput(rewards=rewards, score=rewards.sum(dim=1), aux_loss=rewards.new_zeros(()),
                              member_rewards=member_rewards, member_scores=member_scores)

    def forward_blocks(self, observations: torch.Tensor, actions: torch.Tensor, timesteps: torch.Tensor,
                       mask: torch.Tensor) -> EnsembleOutput:
        """Member m scores only its own mini-batch: one batched pass over M different batches of b pairs.

        The 2Mb segments come as the trainer gathers M per-member batches of b pairs (rows (M, b) flattened):
        the first segments of blocks 0..M-1, then their second segments. `score` and `rewards` keep that layout,
        each segment scored by its own block's member, so pair_logits(score) lines up with the (M*b,) labels;
        member_scores is (M, 2b), member m's [first b, second b].
        """
        self.check_inputs(observations, actions, timesteps, mask)
        n, t = observations.shape[:2]
        m = self.members
        if n % (2 * m):
            raise ValueError(f"forward_blocks needs 2 * {m} * b segments, got {n}")
        b = n // (2 * m)
        x = torch.cat([self.normalizer(observations), actions], dim=-1)  # (2Mb, T, d)
        x = x.reshape(2, m, b * t, -1).transpose(0, 1).reshape(m, 2 * b * t, -1)  # (M, 2b*T, d), block m's rows
        blocked_mask = mask.reshape(2, m, b, t).transpose(0, 1).reshape(m, 2 * b, t)  # (M, 2b, T)
        member_rewards = self.member_step_rewards(x).reshape(m, 2 * b, t) * blocked_mask  # (M, 2b, T)
        member_scores = member_rewards.sum(dim=2)  # (M, 2b)
        rewards = member_rewards.reshape(m, 2, b, t).transpose(0, 1).reshape(n, t)  # (2Mb, T), input layout
        return EnsembleOutput(rewards=rewards, score=rewards.sum(dim=1), aux_loss=rewards.new_zeros(()),
                              member_rewards=member_rewards, member_scores=member_scores, blocks=True)

    def preference_loss(self, output: RewardOutput, labels: torch.Tensor, annotators: torch.Tensor | None = None
                        ) -> torch.Tensor:
        """Sum over members of each member's mean Bradley-Terry loss (soft targets, ties 0.5/0.5) on its batch:
        the shared batch after `forward`, its own block after `forward_blocks` (labels (M*b,), block-major);
        `annotators` is not read (every member is one Bradley-Terry reward)."""
        scores = output.member_scores if isinstance(output, EnsembleOutput) else None
        if scores is None:
            raise TypeError("MREnsemble.preference_loss needs the EnsembleOutput of MREnsemble.forward")
        b = scores.shape[1] // 2
        logits = scores[:, b:] - scores[:, :b]  # (M, b): R_m(second) - R_m(first)
        y = labels.to(logits.dtype)
        target = y.reshape(self.members, b) if output.blocks else y.expand_as(logits)
        per_member = F.binary_cross_entropy_with_logits(logits, target, reduction="none").mean(dim=1)  # (M,)
        return per_member.sum() + output.aux_loss


@register_model("mr-ensemble")
class MREnsembleControl(MREnsemble):
    """The control for RIME: the same M members, trained on every pair with no filter."""


@register_model("rime")
class Rime(MREnsemble):
    """RIME adapted to a fixed pool: the ensemble trained on the pairs its denoising discriminator keeps."""

    label_filter = "rime"
