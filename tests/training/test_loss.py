from __future__ import annotations

import math

import torch

from prefmoe.models.base import RewardOutput
from prefmoe.training.loss import bradley_terry_loss, pair_logits, preference_loss


def test_pair_logits_are_second_score_minus_first_score() -> None:
    score = torch.tensor([1.0, 2.0, 4.0, 0.0])  # first segments [1, 2], second segments [4, 0]
    assert torch.equal(pair_logits(score), torch.tensor([3.0, -2.0]))


def test_bradley_terry_loss_matches_the_cross_entropy_of_sigmoid_of_the_score_gap() -> None:
    score = torch.tensor([0.0, 1.0, 2.0, 0.0])  # gaps: 2 (second better), -1
    labels = torch.tensor([1.0, 0.0])
    sig = lambda z: 1 / (1 + math.exp(-z))  # noqa: E731
    expected = (-math.log(sig(2.0)) - math.log(1 - sig(-1.0))) / 2
    assert math.isclose(float(bradley_terry_loss(score, labels)), expected, rel_tol=1e-6)


def test_bradley_terry_loss_of_equal_scores_is_log_two() -> None:
    assert math.isclose(float(bradley_terry_loss(torch.zeros(2), torch.tensor([1.0]))), math.log(2), rel_tol=1e-6)


def test_a_tie_is_a_half_half_target_minimised_by_equal_scores() -> None:
    gap = torch.tensor([0.0, 3.0])  # second segment 3 higher
    tie = float(bradley_terry_loss(gap, torch.tensor([0.5])))
    expected = 0.5 * math.log(1 + math.exp(-3.0)) + 0.5 * math.log(1 + math.exp(3.0))
    assert math.isclose(tie, expected, rel_tol=1e-6)
    assert tie > float(bradley_terry_loss(torch.zeros(2), torch.tensor([0.5])))


def test_bradley_terry_loss_stays_finite_for_huge_score_gaps() -> None:
    score = torch.tensor([0.0, 1e4])
    wrong = bradley_terry_loss(score, torch.tensor([0.0]))
    right = bradley_terry_loss(score, torch.tensor([1.0]))
    assert math.isclose(float(wrong), 1e4, rel_tol=1e-6)
    assert float(right) == 0.0


def test_preference_loss_adds_the_models_auxiliary_loss() -> None:
    out = RewardOutput(rewards=torch.zeros(2, 3), score=torch.zeros(2), aux_loss=torch.tensor(0.25))
    assert math.isclose(float(preference_loss(out, torch.tensor([1.0]))), math.log(2) + 0.25, rel_tol=1e-6)
