from __future__ import annotations

import numpy as np
import pytest
import torch

from prefmoe.errors import PrefMoEError
from prefmoe.prefs.pool import PreferencePool
from prefmoe.training.batches import SegmentBank
from tests.conftest import make_dataset


def _pool(start0, start1, seg=5) -> PreferencePool:
    n = len(start0)
    return PreferencePool(start0=np.array(start0, dtype=np.int64), start1=np.array(start1, dtype=np.int64),
                          label=np.ones(n, np.float32), segment_len=seg)


def test_a_pair_batch_holds_the_first_segments_then_the_second_segments() -> None:
    ds = make_dataset(n_episodes=4, length=20)
    bank = SegmentBank(ds, _pool([0, 20, 3], [7, 0, 41]))  # segment 0 shared by two labels
    assert bank.starts.tolist() == [0, 3, 7, 20, 41]
    b = bank.pairs(torch.tensor([0, 1]))
    expected = [0, 20, 7, 0]
    for row, start in enumerate(expected):
        assert torch.equal(b.observations[row], torch.as_tensor(ds.observations[start:start + 5]))
        assert torch.equal(b.actions[row], torch.as_tensor(ds.actions[start:start + 5]))


def test_segments_that_start_an_episode_are_used_with_timesteps_one_to_t_and_full_masks() -> None:
    ds = make_dataset(n_episodes=4, length=20)
    bank = SegmentBank(ds, _pool([0, 20], [40, 60]))  # every segment starts at an episode's first step
    b = bank.pairs(torch.arange(2))
    assert torch.equal(b.timesteps, torch.arange(1, 6).expand(4, 5))
    assert b.mask.all() and b.mask.dtype == torch.bool


def test_the_bank_holds_each_segments_true_return() -> None:
    ds = make_dataset(n_episodes=4, length=20)
    bank = SegmentBank(ds, _pool([2], [30]))
    assert bank.returns == pytest.approx([ds.rewards[2:7].sum(), ds.rewards[30:35].sum()], rel=1e-5)


def test_a_segment_crossing_an_episode_end_is_refused() -> None:
    ds = make_dataset(n_episodes=4, length=20)
    with pytest.raises(PrefMoEError, match="crosses the end of episode"):
        SegmentBank(ds, _pool([0], [18]))


def test_a_pair_batch_carries_each_labels_annotator_and_a_blind_bank_none() -> None:
    ds = make_dataset(n_episodes=4, length=20)
    pool = _pool([0, 20, 3], [7, 0, 41])
    pool.annotator = np.array([5, -1, 2], dtype=np.int64)
    bank = SegmentBank(ds, pool)
    assert bank.pairs(torch.tensor([2, 0, 1])).annotators.tolist() == [2, 5, -1]
    assert bank.without_annotators().pairs(torch.tensor([2, 0])).annotators.tolist() == [-1, -1]
    assert bank.annotators.tolist() == [5, -1, 2]  # the bank itself is left as it was
    assert SegmentBank(ds, _pool([0], [7])).annotators.tolist() == [-1]  # a pool without annotator ids
