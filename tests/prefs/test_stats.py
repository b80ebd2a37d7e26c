from __future__ import annotations

import json
import math

import numpy as np
import pytest

from prefmoe.atomic import json_value
from prefmoe.prefs.pool import PreferencePool
from prefmoe.prefs.stats import format_stats, pool_stats
from tests.prefs.pool_fixtures import make_pool


def _arr(x, dtype) -> np.ndarray | None:
    return None if x is None else np.asarray(x, dtype)


def _pool(label, gt=None, annotator=None, types=None, pair_id=None, p_second=None) -> PreferencePool:
    m = len(label)
    return PreferencePool(
        start0=np.zeros(m, np.int64), start1=np.arange(1, m + 1, dtype=np.int64),
        label=np.asarray(label, np.float32), segment_len=5, annotator=_arr(annotator, np.int64),
        pair_id=_arr(pair_id, np.int64), gt_label=_arr(gt, np.float32), annotator_type=_arr(types, np.int64),
        p_second=_arr(p_second, np.float32),
    )


def test_counts_tie_rate_and_position_bias():
    s = pool_stats(_pool([0, 0, 0, 1, 0.5], annotator=[0, 1, 1, 2, 2]))
    assert (s["n_labels"], s["n_pairs"], s["n_annotators"]) == (5, 5, 3)
    assert s["tie_rate"] == pytest.approx(0.2)
    assert s["position_bias"] == pytest.approx(0.75)


def test_gt_agreement_ignores_ties_on_either_side():
    s = pool_stats(_pool([0, 1, 1, 0.5, 0], gt=[0, 0, 1, 1, 0.5]))
    assert s["gt_agreement"] == pytest.approx(2 / 3)


def test_gt_agreement_per_annotator_and_type():
    s = pool_stats(_pool([0, 0, 1, 1], gt=[0, 1, 1, 1], annotator=[0, 0, 1, 1], types=[5, 5, 7, 7]))
    per = s["gt_agreement_per_annotator"]
    assert (per["n"], per["min"], per["max"], per["mean"]) == (2, 0.5, 1.0, 0.75)
    assert s["gt_agreement_per_type"] == {"5": 0.5, "7": 1.0}


def test_type_count_and_entropy_are_per_annotator():
    s = pool_stats(_pool([0] * 6, annotator=[0, 0, 0, 1, 2, 3], types=[0, 0, 0, 0, 1, 1]))
    assert s["n_types"] == 2
    assert s["annotators_per_type"] == {"0": 2, "1": 2}
    assert s["type_entropy_bits"] == pytest.approx(1.0)


def test_within_and_between_type_agreement_on_redundant_pairs():
    # pair 0: types 0,0 agree; type 1 disagrees with both. pair 1: types 0,1 agree.
    s = pool_stats(_pool([0, 0, 1, 1, 1], annotator=[0, 1, 2, 0, 2], types=[0, 0, 1, 0, 1],
                         pair_id=[0, 0, 0, 1, 1]))
    assert s["within_type_agreement"] == 1.0 and s["within_type_agreement_comparisons"] == 1
    assert s["between_type_agreement"] == pytest.approx(1 / 3)
    assert s["label_agreement"] == pytest.approx(2 / 4)


def test_agreement_is_null_without_redundancy():
    s = pool_stats(_pool([0, 1, 1], annotator=[0, 1, 2], types=[0, 0, 1]))
    assert math.isnan(s["within_type_agreement"]) and math.isnan(s["fleiss_kappa"])
    assert json_value(s)["within_type_agreement"] is None


def test_fleiss_kappa_is_one_for_perfect_agreement_and_low_for_chance():
    perfect = pool_stats(_pool([0, 0, 1, 1, 0.5, 0.5], annotator=[0, 1, 0, 1, 0, 1], pair_id=[0, 0, 1, 1, 2, 2]))
    assert perfect["fleiss_kappa"] == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    label = rng.choice([0.0, 1.0], 3000)
    chance = pool_stats(_pool(label, annotator=np.arange(3000) % 3, pair_id=np.arange(3000) // 3))
    assert abs(chance["fleiss_kappa"]) < 0.05


def test_bayes_ceiling_from_p_second_and_null_when_unknown():
    s = pool_stats(_pool([0, 1, 0.5], p_second=[0.2, 0.6, 0.5]))
    assert s["bayes_ceiling"] == pytest.approx((0.8 + 0.6) / 2)
    assert json_value(pool_stats(_pool([0, 1])))["bayes_ceiling"] is None


def test_stats_without_ground_truth_are_json_with_nulls(toy_dataset):
    s = json_value(pool_stats(make_pool(toy_dataset, ground_truth=False)))
    text = json.dumps(s, allow_nan=False)
    assert json.loads(text)["gt_agreement"] is None


def test_human_table_lists_the_main_numbers(toy_dataset):
    text = format_stats(pool_stats(make_pool(toy_dataset, redundancy=2)))
    for key in ("n_pairs", "tie_rate", "gt_agreement", "bayes_ceiling", "fleiss_kappa"):
        assert key in text


def test_bayes_ceiling_range_is_the_best_predictors_accuracy_spread_on_these_labels():
    p = np.full(25, 0.2)  # every label: the best predictor is right with probability 0.8
    s = pool_stats(_pool(np.zeros(25), p_second=p))
    half = 1.959963984540054 * math.sqrt(25 * 0.8 * 0.2) / 25
    assert s["bayes_ceiling"] == pytest.approx(0.8) and s["bayes_ceiling_n"] == 25
    assert s["bayes_ceiling_ci95"] == [pytest.approx(0.8 - half), pytest.approx(0.8 + half)]


def test_bayes_ceiling_range_is_clipped_to_one():
    s = pool_stats(_pool(np.zeros(4), p_second=np.full(4, 0.02)))
    assert s["bayes_ceiling_ci95"][1] == 1.0
