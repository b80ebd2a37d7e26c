from __future__ import annotations

import numpy as np
import pytest

from prefmoe.errors import PrefMoEError
from prefmoe.prefs.corruption import flip_labels
from tests.prefs.pool_fixtures import make_pool


def test_flip_changes_the_requested_fraction_of_non_tie_labels(toy_dataset):
    pool = make_pool(toy_dataset, n_pairs=200)
    out = flip_labels(pool, 0.2, seed=0)
    non_tie = pool.non_tie_mask()
    changed = out.label != pool.label
    assert changed.sum() == round(0.2 * non_tie.sum())
    assert not changed[~non_tie].any()
    np.testing.assert_array_equal(out.label[changed], 1 - pool.label[changed])
    np.testing.assert_array_equal(out.corrupted, changed)


def test_flip_depends_only_on_pool_and_seed(toy_dataset):
    pool = make_pool(toy_dataset, n_pairs=200)
    a, b, c = flip_labels(pool, 0.3, 1), flip_labels(pool, 0.3, 1), flip_labels(pool, 0.3, 2)
    np.testing.assert_array_equal(a.label, b.label)
    assert not np.array_equal(a.label, c.label)


def test_flip_keeps_earlier_corrupted_flags_and_records_itself(toy_dataset):
    pool = make_pool(toy_dataset, n_pairs=200)
    first = flip_labels(pool, 0.1, 0)
    second = flip_labels(first, 0.1, 1)
    assert (second.corrupted | ~first.corrupted).all()
    assert [c["seed"] for c in second.metadata["corruption"]] == [0, 1]
    assert "corruption" not in pool.metadata


def test_flip_lowers_gt_agreement_as_expected(toy_dataset):
    pool = make_pool(toy_dataset, n_pairs=2000)
    pool.gt_label = np.where(pool.label == 0.5, 0.5, pool.label).astype(np.float32)  # agreement 1 on non-ties
    out = flip_labels(pool, 0.2, 0)
    both = out.non_tie_mask()
    assert np.mean(out.label[both] == out.gt_label[both]) == pytest.approx(0.8, abs=1e-3)


def test_flip_mixes_p_second_so_the_ceiling_stays_a_bound(toy_dataset):
    pool = make_pool(toy_dataset)
    pool.p_second[:] = 1.0
    out = flip_labels(pool, 0.25, 0)
    nt = pool.non_tie_mask()
    np.testing.assert_allclose(out.p_second[nt], 0.75)
    np.testing.assert_allclose(out.p_second[~nt], 1.0)


def test_flip_rate_outside_unit_interval_is_refused(toy_dataset):
    with pytest.raises(PrefMoEError, match="flip rate"):
        flip_labels(make_pool(toy_dataset), 1.5, 0)
