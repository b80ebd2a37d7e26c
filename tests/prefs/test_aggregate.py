from __future__ import annotations

import numpy as np
import pytest

from prefmoe.errors import PrefMoEError
from prefmoe.prefs.aggregate import aggregate, dawid_skene, majority_vote
from prefmoe.prefs.crowd import crowd_config, simulate_pool
from prefmoe.prefs.pool import PreferencePool
from tests.prefs.toy_locomotion import make_locomotion_dataset


def _pool(pair: list[int], ann: list[int], label: list[float], gt: list[float] | None = None) -> PreferencePool:
    pair_a = np.asarray(pair, dtype=np.int64)
    return PreferencePool(
        start0=pair_a * 10, start1=pair_a * 10 + 5, label=np.asarray(label, dtype=np.float32), segment_len=5,
        annotator=np.asarray(ann, dtype=np.int64), pair_id=pair_a,
        gt_label=None if gt is None else np.asarray(gt, dtype=np.float32),
    )


def _agreement(pool: PreferencePool) -> float:
    both = (pool.label != 0.5) & (pool.gt_label != 0.5)
    return float(np.mean(pool.label[both] == pool.gt_label[both]))


def test_majority_vote_takes_the_majority_and_ties_on_splits_or_tie_majorities() -> None:
    pool = _pool(pair=[0, 0, 0, 1, 1, 2, 2, 2], ann=[0, 1, 2, 0, 1, 0, 1, 2],
                 label=[1, 1, 0, 0, 1, 0.5, 0.5, 1])
    out = majority_vote(pool)
    assert out.n_labels == 3
    np.testing.assert_array_equal(out.label, [1.0, 0.5, 0.5])
    np.testing.assert_array_equal(out.start0, [0, 10, 20])
    assert out.metadata["aggregation"]["method"] == "majority"
    assert np.all(out.annotator == -1)


def test_dawid_skene_learns_to_discount_reversed_annotators() -> None:
    rng = np.random.default_rng(0)
    n = 300
    truth = rng.integers(0, 2, n).astype(float)
    pair, ann, label, gt = [], [], [], []
    for i in range(n):
        for a, acc in enumerate([0.8, 0.8, 0.8, 0.1, 0.1]):  # two annotators mostly reverse
            pair.append(i)
            ann.append(a)
            label.append(truth[i] if rng.random() < acc else 1 - truth[i])
            gt.append(truth[i])
    pool = _pool(pair, ann, label, gt=gt)
    mv, ds = majority_vote(pool), dawid_skene(pool)
    assert _agreement(ds) > 0.95 > _agreement(mv) + 0.1
    rel = ds.metadata["aggregation"]["annotators"]
    assert rel["3"]["sensitivity"] < 0.3 and rel["0"]["sensitivity"] > 0.7


def test_dawid_skene_keeps_a_tie_when_most_labels_of_a_pair_are_ties() -> None:
    pool = _pool(pair=[0, 0, 0, 1, 1, 1], ann=[0, 1, 2, 0, 1, 2], label=[0.5, 0.5, 1, 0, 0, 1])
    np.testing.assert_array_equal(dawid_skene(pool).label, [0.5, 0.0])


def test_aggregating_a_redundant_simulated_crowd_beats_single_labels() -> None:
    toy = make_locomotion_dataset(n_episodes=30, length=100)
    pool = simulate_pool(toy, crowd_config("flip", seed=0, n_annotators=20, redundancy=5), 600, 30)
    for method in ("majority", "dawid-skene"):
        out = aggregate(pool, method)
        assert out.n_labels == 600 and out.n_pairs == 600
        out.validate(toy)
        assert _agreement(out) > _agreement(pool) + 0.08


def test_unknown_aggregation_raises() -> None:
    with pytest.raises(PrefMoEError, match="unknown aggregation"):
        aggregate(_pool([0], [0], [1.0]), "median")
