"""Planted structure the reward models must find: routing by a segment feature, and a non-Markovian criterion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tests.training.planted import N_TRAIN, smoothness, train_and_test, two_criteria, two_groups


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def test_prefmoe_with_two_experts_learns_feature_dependent_criteria_and_routes_by_the_feature(tmp_path: Path) -> None:
    # Whether the router splits by the feature depends on the seed: the experts can also learn sign(feature) * a0
    # jointly (seed 0: AMI 1.0; seeds 1 and 2: 0.67 and 0.02, all above their null). Seed 0 is pinned.
    m = train_and_test(tmp_path, two_criteria, "prefmoe", epochs=10, lr=2e-3, experts=2)
    assert m["split"] == "all" and m["n_labels"] == N_TRAIN
    assert m["val_accuracy"] > 0.8
    r = m["routing"]
    assert r["ami_type"] > 0.1
    assert r["ami_type"] > 3 * max(r["ami_type_null"]["null_p95"], 0.01)
    assert r["ami_type_null"]["p_value"] <= 0.01


# Routing the planted switch in every seed, (model, accuracy, MI and AMI bars), seeds 0 / 1 / 2 measured:
# - prefmoe-router-stats-sharp: MI 0.36 / 0.69 / 0.68 nats (log 2 = 0.693) and AMI 0.54 / 1.0 / 1.0;
# - prefmoe-router-likelihood: MI 0.692 and AMI 1.000 in each seed, accuracy 0.943 / 0.935 / 0.933;
# - prefmoe-router-likelihood-sharp: MI 0.692 and AMI 1.000 in each seed, accuracy 0.943 / 0.937 / 0.932;
# the paper router (mixing scores) 0.28 / 0.07 / 0.06 and 1.0 / 0.46 / 0.06, gate temperature alone 1.0 / 1.0 / 0.03.
SWITCH_ROUTERS = [("prefmoe-router-stats-sharp", 0.85, 0.2, 0.3), ("prefmoe-router-likelihood", 0.9, 0.6, 0.9),
                  ("prefmoe-router-likelihood-sharp", 0.9, 0.6, 0.9)]


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow), pytest.param(2, marks=pytest.mark.slow)])
@pytest.mark.parametrize(("model", "accuracy", "mi", "ami"), SWITCH_ROUTERS)
def test_a_routing_variant_routes_the_feature_switch_in_every_seed(tmp_path: Path, seed: int, model: str,
                                                                     accuracy: float, mi: float, ami: float) -> None:
    m = train_and_test(tmp_path, two_criteria, model, epochs=10, lr=2e-3, seed=seed, experts=2)
    r = m["routing"]
    assert m["val_accuracy"] > accuracy
    assert r["mutual_information"] > mi and r["ami_type"] > ami
    assert r["ami_type_null"]["p_value"] <= 0.01


def test_prefmmt_learns_smoothness_preferences(tmp_path: Path) -> None:
    m = train_and_test(tmp_path, smoothness, "prefmmt", epochs=12, lr=3e-3)
    assert m["val_accuracy"] > 0.72


def test_markovian_reward_stays_near_chance_on_smoothness_preferences(tmp_path: Path) -> None:
    m = train_and_test(tmp_path, smoothness, "mr", epochs=15, lr=3e-3, mr_hidden=64)
    assert 0.38 < m["val_accuracy"] < 0.62


@pytest.mark.slow
@pytest.mark.parametrize("model", ["prefmoe", "pt"])
def test_other_sequence_models_learn_smoothness_preferences(tmp_path: Path, model: str) -> None:
    m = train_and_test(tmp_path, smoothness, model, epochs=20, lr=3e-3, experts=2)
    assert m["val_accuracy"] > 0.7


def test_annotator_memberships_separate_two_groups_with_opposite_criteria_and_approach_the_ceiling(
        tmp_path: Path) -> None:
    # The model's defaults (EM steps, rationality): seeds 0-2 all give AMI 1.0, every annotator confident, accuracy
    # 0.86-0.87 (ceiling 0.885); gradient memberships alone gave 0.84-0.87; PrefMMT on the same labels: 0.58.
    m = train_and_test(tmp_path, two_groups, "prefmoe-annotator", epochs=10, lr=2e-3, experts=2)
    a = m["annotators"]
    assert a["ami_type"] == pytest.approx(1.0) and a["ami_type_null"]["p_value"] <= 0.05
    assert a["confident_share"] >= 0.75 and sorted(a["expert_annotators"]) == [8, 8]
    assert m["val_accuracy"] > m["bayes_ceiling"] - 0.08
    assert m["val_accuracy"] > a["population_accuracy"] + 0.15  # the annotator is what tells the groups apart


def test_annotator_memberships_collapse_to_uniform_without_their_learning_rate_scale(tmp_path: Path) -> None:
    # Gradient memberships only (no EM steps): at the network's learning rate the logits move ~lr per step, they
    # stay where they start (here uniform), the model is the uniform mixture and predicts like a content-only model
    # (0.58; PrefMMT 0.58; scale 100: 0.86).
    m = train_and_test(tmp_path, two_groups, "prefmoe-annotator", epochs=10, lr=2e-3, experts=2,
                       membership_lr_scale=1.0, membership_init=0.0, membership_em_start=0,
                       annotator_rationality=False)
    a = m["annotators"]
    assert a["membership_entropy"] > 0.99 * np.log(2) and a["confident_share"] == 0.0
    assert m["val_accuracy"] < a["population_accuracy"] + 0.03
