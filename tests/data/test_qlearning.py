"""D4RL's qlearning order: dropped timeout transitions and index mapping to the full order."""

from __future__ import annotations

import numpy as np
import pytest

from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.qlearning import full_from_qlearning, qlearning_arrays, qlearning_contiguous, qlearning_indices
from prefmoe.errors import PrefMoEError
from tests.conftest import make_dataset


def _d4rl_qlearning_rows(ds: OfflineDataset) -> list[int]:
    """The rows D4RL's `qlearning_dataset` keeps, as its loop does (terminate_on_end=False, with timeouts)."""
    kept = []
    for i in range(ds.n_transitions - 1):
        final_timestep = ds.timeouts[i]
        if final_timestep:
            continue
        kept.append(i)
    return kept


def _toy() -> OfflineDataset:
    # episodes: [0..3] timeout at 3; [4..5] terminal at 5; [6..9] terminal AND timeout at 9; [10..12] timeout at 12
    n = 13
    terminals = np.zeros(n, bool)
    timeouts = np.zeros(n, bool)
    timeouts[[3, 9, 12]] = True
    terminals[[5, 9]] = True
    obs = np.arange(n, dtype=np.float32)[:, None] * np.ones((1, 2), np.float32)
    return OfflineDataset(obs, np.zeros((n, 1)), np.arange(n, dtype=np.float32), obs + 0.5, terminals, timeouts,
                          source="toy.hdf5")


def test_timeout_transitions_are_dropped_terminals_kept() -> None:
    np.testing.assert_array_equal(qlearning_indices(_toy()), [0, 1, 2, 4, 5, 6, 7, 8, 10, 11])


def test_indices_match_d4rls_loop_on_random_datasets() -> None:
    for seed in range(3):
        ds = make_dataset(n_episodes=7, length=9, seed=seed, terminate_every=2)
        np.testing.assert_array_equal(qlearning_indices(ds), _d4rl_qlearning_rows(ds))


def test_last_transition_is_never_in_the_view() -> None:
    ds = make_dataset(n_episodes=3, length=4, terminate_every=1)  # every episode terminates, no timeouts
    idx = qlearning_indices(ds)
    assert idx.size == ds.n_transitions - 1
    assert idx[-1] == ds.n_transitions - 2


def test_terminate_on_end_keeps_timeouts() -> None:
    np.testing.assert_array_equal(qlearning_indices(_toy(), terminate_on_end=True), np.arange(12))


def test_qlearning_row_j_is_full_row_idx_j() -> None:
    ds = _toy()
    q = qlearning_arrays(ds)
    idx = qlearning_indices(ds)
    np.testing.assert_array_equal(q["rewards"], ds.rewards[idx])
    np.testing.assert_array_equal(q["terminals"], [False, False, False, False, True, False, False, False, False,
                                                   False])
    # D4RL takes the next observation from the next row, not from next_observations
    np.testing.assert_array_equal(q["next_observations"], ds.observations[idx + 1])


def test_full_from_qlearning_maps_starts() -> None:
    np.testing.assert_array_equal(full_from_qlearning(_toy(), np.array([0, 3, 8])), [0, 4, 10])


def test_full_from_qlearning_accepts_segments_inside_one_episode() -> None:
    np.testing.assert_array_equal(full_from_qlearning(_toy(), np.array([0, 5]), length=3), [0, 6])


def test_a_segment_spanning_a_dropped_timeout_is_rejected() -> None:
    # qlearning rows 1..3 are full rows 1, 2, 4: they skip the dropped timeout at 3
    with pytest.raises(PrefMoEError, match=r"toy.hdf5: query 1 \(qlearning rows 1..3\) skips a dropped timeout"):
        full_from_qlearning(_toy(), np.array([0, 1]), length=3, what="query")


def test_a_segment_past_the_view_is_rejected() -> None:
    with pytest.raises(PrefMoEError, match="qlearning index 9 with length 2, outside the qlearning view's 10"):
        full_from_qlearning(_toy(), np.array([9]), length=2)
    with pytest.raises(PrefMoEError, match="outside"):
        full_from_qlearning(_toy(), np.array([-1]))


def test_qlearning_contiguous_flags_segments_without_gaps() -> None:
    np.testing.assert_array_equal(qlearning_contiguous(_toy(), np.array([0, 1, 5, 8, 9, -1]), 2),
                                  [True, True, True, True, False, False])
    np.testing.assert_array_equal(qlearning_contiguous(_toy(), np.array([0, 1]), 3), [True, False])
