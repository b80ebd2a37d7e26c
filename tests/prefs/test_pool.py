from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from prefmoe.errors import PrefMoEError
from prefmoe.prefs.pool import PreferencePool
from tests.conftest import make_dataset
from tests.prefs.pool_fixtures import make_pool


def test_valid_pool_passes_validation_against_its_dataset(toy_dataset):
    make_pool(toy_dataset).validate(toy_dataset)


def test_label_outside_the_set_is_rejected(toy_dataset):
    pool = make_pool(toy_dataset)
    pool.label[3] = 0.7
    with pytest.raises(PrefMoEError, match=r"label 3 is .*0\.7"):
        pool.validate()


def test_arrays_of_different_length_are_rejected(toy_dataset):
    pool = make_pool(toy_dataset)
    pool.annotator = pool.annotator[:-1]
    with pytest.raises(PrefMoEError, match="'annotator' has"):
        pool.validate()


def test_index_outside_the_dataset_is_rejected(toy_dataset):
    pool = make_pool(toy_dataset)
    pool.start1[5] = toy_dataset.n_transitions - 2
    with pytest.raises(PrefMoEError, match="outside the dataset"):
        pool.validate(toy_dataset)


def test_negative_index_is_rejected(toy_dataset):
    pool = make_pool(toy_dataset)
    pool.start0[0] = -1
    with pytest.raises(PrefMoEError, match="outside the dataset"):
        pool.validate(toy_dataset)


def test_segment_crossing_an_episode_end_is_rejected(toy_dataset):
    pool = make_pool(toy_dataset)
    pool.start0[2] = toy_dataset.episode_ends[0] - 3  # 10-step segment from 3 steps before the end
    with pytest.raises(PrefMoEError, match="crosses the end of episode 0"):
        pool.validate(toy_dataset)


def test_pool_for_another_dataset_names_both_fingerprints(toy_dataset):
    pool = make_pool(toy_dataset)
    other = make_dataset(seed=1)
    other.source = "other.hdf5"
    with pytest.raises(PrefMoEError, match=r"built for dataset toy \(fingerprint [0-9a-f]+\), not other.hdf5"):
        pool.validate(other)


def test_p_second_outside_unit_interval_is_rejected(toy_dataset):
    pool = make_pool(toy_dataset)
    pool.p_second[0] = 1.5
    with pytest.raises(PrefMoEError, match="p_second 0"):
        pool.validate()


def test_select_keeps_every_array_aligned(toy_dataset):
    pool = make_pool(toy_dataset, redundancy=2)
    sub = pool.select(np.array([4, 1]))
    assert sub.n_labels == 2
    for name in ("start0", "label", "annotator", "gt_label", "p_second", "pair_id"):
        np.testing.assert_array_equal(getattr(sub, name), getattr(pool, name)[[4, 1]])


def test_select_by_mask_without_pair_ids_keeps_pair_identity(toy_dataset):
    pool = dataclasses.replace(make_pool(toy_dataset, redundancy=2), pair_id=None)
    mask = np.arange(pool.n_labels) % 3 == 0
    sub = pool.select(mask)
    np.testing.assert_array_equal(sub.pair_id, pool.pair_ids()[mask])


def test_split_puts_all_labels_of_a_pair_on_one_side(toy_dataset):
    pool = make_pool(toy_dataset, n_pairs=100, redundancy=3)
    train, val = pool.split(0.1, seed=0)
    assert set(train.pairs()).isdisjoint(val.pairs())
    assert train.n_labels + val.n_labels == pool.n_labels
    assert val.n_pairs == 10


def test_split_is_seeded(toy_dataset):
    pool = make_pool(toy_dataset, n_pairs=100)
    a, b, c = pool.split(0.1, 0)[1], pool.split(0.1, 0)[1], pool.split(0.1, 1)[1]
    np.testing.assert_array_equal(a.pairs(), b.pairs())
    assert not np.array_equal(a.pairs(), c.pairs())


def test_pairs_without_pair_id_group_identical_segments(toy_dataset):
    pool = PreferencePool(start0=np.array([0, 0, 50]), start1=np.array([20, 20, 90]),
                          label=np.array([0, 1, 0.5], np.float32), segment_len=5)
    np.testing.assert_array_equal(pool.pair_ids(), [0, 0, 1])
    assert pool.n_pairs == 2


def test_non_tie_mask_and_ground_truth_flag(toy_dataset):
    pool = make_pool(toy_dataset)
    np.testing.assert_array_equal(pool.non_tie_mask(), pool.label != 0.5)
    assert pool.has_ground_truth
    assert not make_pool(toy_dataset, ground_truth=False).has_ground_truth


def test_with_labels_replaces_labels_and_validates(toy_dataset):
    pool = make_pool(toy_dataset)
    flipped = pool.with_labels(1.0 - pool.label, source="x")
    np.testing.assert_array_equal(flipped.label, 1.0 - pool.label)
    assert flipped.source == "x"
    with pytest.raises(PrefMoEError, match="labels must be"):
        pool.with_labels(np.full(pool.n_labels, 2.0))


def test_a_negative_start_is_refused_without_a_dataset(toy_dataset):
    pool = make_pool(toy_dataset)
    pool.start1[4] = -3
    with pytest.raises(PrefMoEError, match=r"start1 of label 4 is -3; segment starts must be 0 or more"):
        pool.validate()


def test_a_segment_past_the_recorded_dataset_size_is_refused_without_a_dataset(toy_dataset):
    pool = make_pool(toy_dataset)
    pool.start0[7] = toy_dataset.n_transitions - 5
    with pytest.raises(PrefMoEError, match=r"start0 of label 7 is 235, so its 10-step segment ends past the 240 "
                                           r"transitions"):
        pool.validate()


@pytest.mark.parametrize("length", [0, -5, 10**9, True, 2.5])
def test_an_absurd_segment_length_is_refused(toy_dataset, length):
    pool = make_pool(toy_dataset)
    pool.segment_len = length
    with pytest.raises(PrefMoEError, match=r"segment_len must be an integer from 1 to 10000"):
        pool.validate()


def test_a_pool_that_records_no_dataset_size_only_checks_the_starts_are_not_negative(toy_dataset):
    pool = make_pool(toy_dataset)
    del pool.metadata["dataset_transitions"]
    pool.start0[0] = 10**6
    pool.validate()
    pool.start0[0] = -1
    with pytest.raises(PrefMoEError, match="must be 0 or more"):
        pool.validate()


def test_the_repr_shows_sizes_and_source_not_the_arrays(toy_dataset):
    pool = make_pool(toy_dataset, n_pairs=60)
    text = repr(pool)
    assert text.startswith(f"PreferencePool({pool.source}: 60 labels of 60 pairs, segment_len 10, ")
    assert "array" not in text and len(text) < 200
