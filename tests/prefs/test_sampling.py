from __future__ import annotations

import numpy as np
import pytest

from prefmoe.errors import PrefMoEError
from prefmoe.prefs.sampling import DEFAULT_N_PAIRS, SEGMENT_LEN_PRESETS, sample_pairs, segment_returns
from tests.conftest import SHARED_DATA, make_dataset, requires_shared_data


def test_uniform_pairs_lie_inside_episodes_and_differ(toy_dataset):
    s0, s1 = sample_pairs(toy_dataset, 500, 12, np.random.default_rng(0))
    assert s0.shape == s1.shape == (500,)
    toy_dataset.check_segments(s0, 12)
    toy_dataset.check_segments(s1, 12)
    assert (s0 != s1).all()


def test_sampling_is_seeded(toy_dataset):
    a = sample_pairs(toy_dataset, 50, 10, np.random.default_rng(3))
    b = sample_pairs(toy_dataset, 50, 10, np.random.default_rng(3))
    c = sample_pairs(toy_dataset, 50, 10, np.random.default_rng(4))
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.array_equal(a[0], c[0])


def test_uniform_covers_every_episode(toy_dataset):
    s0, _ = sample_pairs(toy_dataset, 2000, 10, np.random.default_rng(0))
    episodes = np.searchsorted(toy_dataset.episode_ends, s0, side="right")
    assert set(episodes.tolist()) == set(range(toy_dataset.n_episodes))


def test_stratified_pairs_span_the_return_range():
    ds = make_dataset(n_episodes=20, length=60)
    ds.rewards[:] = np.repeat(np.r_[np.zeros(19), 5.0], 60)  # one high-return episode in twenty
    rng = np.random.default_rng(0)
    s0, s1 = sample_pairs(ds, 400, 10, rng, mode="stratified", n_strata=4)
    ds.check_segments(np.r_[s0, s1], 10)
    assert (s0 != s1).all()
    high = np.mean(segment_returns(ds, np.r_[s0, s1], 10) > 0)
    u0, u1 = sample_pairs(ds, 400, 10, np.random.default_rng(0))
    high_uniform = np.mean(segment_returns(ds, np.r_[u0, u1], 10) > 0)
    assert high > 0.2 > 0.1 > high_uniform  # the top quartile gets a quarter of the segments


def test_segment_longer_than_every_episode_is_a_clear_error(toy_dataset):
    with pytest.raises(PrefMoEError, match="use a shorter segment length"):
        sample_pairs(toy_dataset, 10, 41, np.random.default_rng(0))


def test_unknown_mode_is_refused(toy_dataset):
    with pytest.raises(PrefMoEError, match="unknown sampling mode"):
        sample_pairs(toy_dataset, 10, 5, np.random.default_rng(0), mode="greedy")


def test_presets_are_the_documented_values():
    assert SEGMENT_LEN_PRESETS == {"paper": 200, "cpu": 50, "smoke": 20}
    assert DEFAULT_N_PAIRS == 2000


def test_stratified_pairs_every_stratum_combination_equally_often():
    ds = make_dataset(n_episodes=10, length=50)
    s0, s1 = sample_pairs(ds, 160, 10, np.random.default_rng(1), mode="stratified", n_strata=4)
    cand = ds.segment_starts(10)
    edges = np.quantile(segment_returns(ds, cand, 10), [0.25, 0.5, 0.75])
    b0 = np.searchsorted(edges, segment_returns(ds, s0, 10))
    b1 = np.searchsorted(edges, segment_returns(ds, s1, 10))
    counts = np.bincount(b0 * 4 + b1, minlength=16)
    assert counts.min() >= 8 and counts.max() <= 12  # 10 each, up to quantile-edge rounding


@requires_shared_data
def test_paper_length_pairs_on_shared_hopper_data_validate_as_a_pool(tmp_path):
    from prefmoe.data.hdf5 import load_hdf5
    from prefmoe.prefs.pool import PreferencePool, dataset_metadata

    ds = load_hdf5(SHARED_DATA / "hopper-medium-replay.hdf5")
    s0, s1 = sample_pairs(ds, DEFAULT_N_PAIRS, SEGMENT_LEN_PRESETS["paper"], np.random.default_rng(0),
                          mode="stratified")
    pool = PreferencePool(s0, s1, np.zeros(s0.size, np.float32), 200, metadata=dataset_metadata(ds))
    pool.save(tmp_path / "p.pool")
    assert PreferencePool.load(tmp_path / "p.pool", ds).n_pairs == DEFAULT_N_PAIRS
