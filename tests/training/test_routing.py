from __future__ import annotations

import math

import numpy as np
import pytest

from prefmoe.training.routing import ami_with_null, entropy, pair_experts, routing_mutual_information, routing_report


def test_a_constant_router_has_zero_mutual_information_balanced_or_not() -> None:
    assert routing_mutual_information(np.full((50, 4), 0.25)) == pytest.approx(0.0, abs=1e-12)
    assert routing_mutual_information(np.tile([0.7, 0.1, 0.1, 0.1], (50, 1))) == pytest.approx(0.0, abs=1e-12)


def test_one_hot_gates_spread_evenly_reach_log_k_mutual_information() -> None:
    gates = np.eye(4)[np.arange(40) % 4]
    assert routing_mutual_information(gates) == pytest.approx(math.log(4))
    assert entropy(gates).mean() == pytest.approx(0.0)


def test_pair_expert_is_the_argmax_of_the_mean_of_both_segments_weights() -> None:
    pair_gates = np.array([[[0.9, 0.1], [0.0, 1.0]],  # mean (0.45, 0.55) -> expert 1
                           [[0.6, 0.4], [0.6, 0.4]]])
    assert pair_experts(pair_gates).tolist() == [1, 0]


def test_ami_of_a_perfect_assignment_lies_far_above_its_permutation_null() -> None:
    truth = np.arange(200) % 2
    stats = ami_with_null(1 - truth, truth, n_shuffles=100, seed=0)
    assert stats["ami"] == pytest.approx(1.0)
    assert stats["null_p95"] < 0.05 and stats["p_value"] == pytest.approx(1 / 101)


def test_ami_of_an_unrelated_assignment_is_not_significant() -> None:
    rng = np.random.default_rng(1)
    stats = ami_with_null(rng.integers(0, 2, 300), rng.integers(0, 3, 300), n_shuffles=100, seed=0)
    assert abs(stats["ami"]) < 0.02 and stats["p_value"] > 0.05


def test_routing_report_gives_none_for_missing_or_uninformative_truth_and_skips_unknown_rows() -> None:
    truth = np.arange(60) % 2
    gates = np.eye(2)[truth][:, None, :].repeat(2, axis=1)  # (60, 2, 2): each pair routed by its truth
    annotator = truth.copy()
    annotator[:10] = -1  # unknown annotators are left out, not a class of their own
    report = routing_report(gates, {"type": truth, "annotator": annotator, "corrupted": np.zeros(60, bool),
                                    "missing": None}, n_shuffles=20, seed=0)
    assert report["utilization"] == pytest.approx([0.5, 0.5])
    assert report["mutual_information"] == pytest.approx(math.log(2))
    assert report["ami_type"] == pytest.approx(1.0) and report["ami_annotator"] == pytest.approx(1.0)
    assert report["ami_corrupted"] is None and report["ami_missing"] is None
    assert report["ami_type_null"]["p_value"] == pytest.approx(1 / 21)


def test_load_by_type_is_each_types_mean_pair_gates():
    from prefmoe.training.routing import routing_report

    gates = np.array([[[1.0, 0.0], [1.0, 0.0]], [[0.0, 1.0], [0.5, 0.5]], [[0.2, 0.8], [0.2, 0.8]]])  # (3, 2, K=2)
    report = routing_report(gates, {"type": np.array([0, 1, -1])}, n_shuffles=0)
    assert report["load_by_type"] == {"0": [1.0, 0.0], "1": [0.25, 0.75]}


def test_membership_report_reads_each_annotators_argmax_expert_against_its_type():
    from prefmoe.training.routing import membership_report

    types = np.arange(40) % 2
    q = np.where(types[:, None] == np.arange(3)[None, :], 0.95, 0.0)  # (40, 3): type t holds expert t
    q[:, :2] += 0.05 * (1 - np.eye(2)[types])  # and 0.05 on the other; expert 2 nobody holds
    report = membership_report(np.arange(100, 140), q, q.mean(0), types, n_shuffles=50, seed=0)
    assert report["ami_type"] == pytest.approx(1.0) and report["ami_type_null"]["p_value"] == pytest.approx(1 / 51)
    assert report["expert_annotators"] == [20, 20, 0] and report["confident_share"] == 1.0
    assert report["annotators"][3] == {"id": 103, "type": 1, "expert": 1, "weight": pytest.approx(0.95)}


def test_membership_report_measures_the_grouping_against_the_types_the_labels_can_tell_apart():
    from prefmoe.training.routing import membership_report

    types = np.arange(30) % 3  # types 0 and 2 label alike: groups [0, 1, 0]
    expert = np.where(types == 1, 1, 0)  # a model that recovers the two groups exactly
    q = np.eye(2)[expert] * 0.9 + 0.05
    report = membership_report(np.arange(30), q, q.mean(0), types, n_shuffles=20, groups=np.array([0, 1, 0]))
    assert report["ami_group"] == pytest.approx(1.0) and report["type_groups"] == [0, 1, 0]
    assert report["ami_type"] == pytest.approx(report["ami_type_ceiling"])  # the most it can reach on this pool
    assert 0.5 < report["ami_type_ceiling"] < 0.9  # two groups for three types: less than 1 whatever the model
    plain = membership_report(np.arange(30), q, q.mean(0), types, n_shuffles=20)
    assert "ami_type_ceiling" not in plain and plain["ami_type"] == report["ami_type"]


def test_membership_report_leaves_annotators_of_unknown_type_out_of_the_ami_and_counts_unsure_ones():
    from prefmoe.training.routing import membership_report

    q = np.array([[0.6, 0.4], [0.2, 0.8], [0.5, 0.5], [0.99, 0.01]])
    report = membership_report(np.arange(4), q, q.mean(0), np.array([0, 1, -1, -1]), n_shuffles=10)
    assert report["n_typed"] == 2 and report["confident_share"] == pytest.approx(0.25)
    no_types = membership_report(np.arange(4), q, q.mean(0), np.full(4, -1), n_shuffles=10)
    assert no_types["ami_type"] is None and no_types["ami_type_null"] is None


def test_annotator_types_are_read_from_each_annotators_labels_and_unknown_otherwise():
    from prefmoe.training.routing import annotator_types

    annotator, types = np.array([7, 3, 7, 3, 9]), np.array([1, 0, 1, 0, 2])
    assert annotator_types(np.array([3, 7, 5]), annotator, types).tolist() == [0, 1, -1]
    assert annotator_types(np.array([3, 7]), annotator, None).tolist() == [-1, -1]
