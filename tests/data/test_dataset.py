"""OfflineDataset: episodes, segments that never cross an episode end, validation, fingerprints."""

from __future__ import annotations

import numpy as np
import pytest

from prefmoe.data.dataset import OfflineDataset
from prefmoe.errors import PrefMoEError
from tests.conftest import make_dataset


def _arrays(ds: OfflineDataset) -> dict[str, np.ndarray]:
    return {
        "observations": ds.observations.copy(), "actions": ds.actions.copy(), "rewards": ds.rewards.copy(),
        "next_observations": ds.next_observations.copy(), "terminals": ds.terminals.copy(),
        "timeouts": ds.timeouts.copy(),
    }


def _uneven() -> OfflineDataset:
    """Episodes of lengths 3, 1, 5 and a last one of 4 whose end carries no flag (data cut short)."""
    lengths = [3, 1, 5, 4]
    n = sum(lengths)
    terminals = np.zeros(n, bool)
    timeouts = np.zeros(n, bool)
    terminals[2] = True
    timeouts[3] = True
    terminals[8] = True
    obs = np.arange(n * 2, dtype=np.float32).reshape(n, 2)
    return OfflineDataset(obs, np.zeros((n, 1)), np.arange(n, dtype=np.float32), obs + 1, terminals, timeouts,
                          source="uneven.hdf5")


def test_episode_boundaries_follow_terminals_and_timeouts() -> None:
    ds = _uneven()
    assert ds.n_episodes == 4
    np.testing.assert_array_equal(ds.episode_starts, [0, 3, 4, 9])
    np.testing.assert_array_equal(ds.episode_ends, [3, 4, 9, 13])
    np.testing.assert_array_equal(ds.episode_lengths, [3, 1, 5, 4])


def _walk(n: int, terminals: list[int], reset_after: list[int]) -> OfflineDataset:
    """One trajectory of n steps whose next observation is the next row's, except after `reset_after` steps."""
    obs = np.arange(n + 1, dtype=np.float32)[:, None].repeat(2, axis=1)
    next_obs = obs[1:].copy()
    next_obs[reset_after] = -1.0  # the episode ended there and the next row is a reset
    flags = np.zeros(n, bool)
    flags[terminals] = True
    return OfflineDataset(obs[:-1], np.zeros((n, 1)), np.zeros(n, np.float32), next_obs, flags, np.zeros(n, bool))


def test_a_terminal_the_trajectory_runs_on_from_does_not_end_the_episode() -> None:
    # D4RL's AntMaze: terminals on the steps near the goal while the ant walks on; a reset after one ends it
    ds = _walk(10, terminals=[2, 3, 6], reset_after=[6])
    np.testing.assert_array_equal(ds.episode_starts, [0, 7])
    np.testing.assert_array_equal(ds.episode_lengths, [7, 3])
    assert ds.terminals[[2, 3]].all()  # still terminals: a learner does not bootstrap past them


def test_a_timeout_ends_the_episode_even_when_the_trajectory_runs_on() -> None:
    ds = _walk(6, terminals=[], reset_after=[])
    timeouts = ds.timeouts.copy()
    timeouts[2] = True
    ds = OfflineDataset(ds.observations, ds.actions, ds.rewards, ds.next_observations, ds.terminals, timeouts)
    np.testing.assert_array_equal(ds.episode_starts, [0, 3])


def test_last_transition_ends_an_episode_without_a_flag() -> None:
    ds = _uneven()
    assert not (ds.terminals[-1] or ds.timeouts[-1])
    assert ds.episode_ends[-1] == ds.n_transitions


def test_episode_index_and_step_in_episode_restart_at_each_episode() -> None:
    ds = _uneven()
    np.testing.assert_array_equal(ds.episode_index(), [0, 0, 0, 1, 2, 2, 2, 2, 2, 3, 3, 3, 3])
    np.testing.assert_array_equal(ds.step_in_episode(), [0, 1, 2, 0, 0, 1, 2, 3, 4, 0, 1, 2, 3])


def test_episode_returns_sum_each_episode() -> None:
    ds = _uneven()
    np.testing.assert_allclose(ds.episode_returns(), [0 + 1 + 2, 3, 4 + 5 + 6 + 7 + 8, 9 + 10 + 11 + 12])
    np.testing.assert_allclose(ds.episode_returns(np.ones(13)), [3, 1, 5, 4])


def test_iter_episodes_yields_every_transition_once_in_order() -> None:
    ds = make_dataset(n_episodes=4, length=7)
    episodes = list(ds.iter_episodes())
    assert len(episodes) == 4
    np.testing.assert_array_equal(np.concatenate([e["rewards"] for e in episodes]), ds.rewards)
    assert all(e["terminals"][-1] or e["timeouts"][-1] for e in episodes)


def test_episode_includes_infos() -> None:
    ds = make_dataset(n_episodes=2, length=5)
    ds.infos["success"] = np.arange(10) >= 8
    np.testing.assert_array_equal(ds.episode(1)["infos/success"], [False, False, False, True, True])


def test_episode_out_of_range_names_the_source() -> None:
    for read in (OfflineDataset.episode, OfflineDataset.episode_dataset):
        with pytest.raises(PrefMoEError, match="uneven.hdf5: episode 4 out of range"):
            read(_uneven(), 4)


def test_episode_dataset_is_that_episode_alone_with_its_infos_and_metadata() -> None:
    ds = _walk(10, terminals=[2, 3, 6], reset_after=[6])  # episode 0 keeps terminals it runs on from
    ds.infos["success"] = np.arange(10) >= 5
    ds.metadata["task"] = "t"
    one = ds.episode_dataset(0)
    assert one.n_episodes == 1 and one.n_transitions == 7 and one.metadata == ds.metadata
    np.testing.assert_array_equal(one.observations, ds.observations[:7])
    np.testing.assert_array_equal(one.infos["success"], ds.infos["success"][:7])
    np.testing.assert_array_equal(one.segment_starts(3), ds.segment_starts(3)[ds.segment_starts(3) < 7])
    last = ds.episode_dataset(1)
    np.testing.assert_array_equal(last.rewards, ds.rewards[7:])


def test_segment_starts_never_cross_an_episode_end() -> None:
    ds = _uneven()
    starts = ds.segment_starts(3)
    # lengths 3, 1, 5, 4 give 1, 0, 3, 2 windows
    np.testing.assert_array_equal(starts, [0, 4, 5, 6, 9, 10])
    ep = ds.episode_index()
    assert (ep[starts] == ep[starts + 2]).all()


def test_segment_starts_include_each_episodes_first_step() -> None:
    ds = make_dataset(n_episodes=5, length=12)
    starts = set(ds.segment_starts(12).tolist())
    assert starts == set(ds.episode_starts.tolist())


def test_segment_starts_cover_all_windows_on_random_episodes() -> None:
    rng = np.random.default_rng(3)
    lengths = rng.integers(1, 30, size=25)
    n = int(lengths.sum())
    timeouts = np.zeros(n, bool)
    timeouts[np.cumsum(lengths) - 1] = True
    obs = rng.normal(size=(n, 3))
    ds = OfflineDataset(obs, rng.normal(size=(n, 2)), rng.normal(size=n), obs, np.zeros(n, bool), timeouts)
    for length in (1, 5, 17):
        starts = ds.segment_starts(length)
        ds.check_segments(starts, length)
        expected = [s for s in range(n - length + 1)
                    if len(set(ds.episode_index()[s:s + length].tolist())) == 1]
        np.testing.assert_array_equal(starts, expected)


def test_segment_starts_empty_when_longer_than_every_episode() -> None:
    assert make_dataset(n_episodes=2, length=5).segment_starts(6).size == 0


def test_segment_length_must_be_positive() -> None:
    with pytest.raises(PrefMoEError, match="must be positive"):
        make_dataset().segment_starts(0)


def test_check_segments_accepts_a_segment_ending_at_an_episode_end() -> None:
    ds = _uneven()
    ds.check_segments(np.array([0, 3, 4, 9]), 1)
    ds.check_segments(np.array([4]), 5)


def test_check_segments_rejects_a_segment_crossing_an_episode_end() -> None:
    with pytest.raises(PrefMoEError, match=r"uneven.hdf5: query 1 \[2, 4\) crosses the end of episode 0 at 3"):
        _uneven().check_segments(np.array([0, 2]), 2, what="query")


def test_check_segments_rejects_a_segment_outside_the_dataset() -> None:
    with pytest.raises(PrefMoEError, match="segment 0 starts at 11 with length 3, outside"):
        _uneven().check_segments(np.array([11]), 3)
    with pytest.raises(PrefMoEError, match="starts at -1"):
        _uneven().check_segments(np.array([-1]), 1)


def test_segments_gather_windows_with_timesteps() -> None:
    ds = _uneven()
    seg = ds.segments(np.array([4, 9]), 3, fields=("observations", "rewards"))
    assert seg["observations"].shape == (2, 3, 2)
    np.testing.assert_array_equal(seg["rewards"], [[4, 5, 6], [9, 10, 11]])
    np.testing.assert_array_equal(seg["timesteps"], [[1, 2, 3], [1, 2, 3]])


def test_segments_gather_infos_fields() -> None:
    ds = make_dataset(n_episodes=1, length=6)
    ds.infos["success"] = np.arange(6) % 2 == 0
    seg = ds.segments(np.array([1]), 3, fields=("infos/success",))
    np.testing.assert_array_equal(seg["infos/success"], [[False, True, False]])


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("actions", np.zeros((5, 2)), "field 'actions' has 5 rows, 'observations' has 240"),
        ("rewards", np.zeros((240, 2)), "field 'rewards' must be 1-D"),
        ("rewards", np.float32(1.0), "field 'rewards' is a scalar"),
        ("next_observations", np.zeros((240, 4)), "field 'next_observations' has shape"),
        ("observations", np.zeros(240), "field 'observations' must be 2-D"),
        ("actions", np.zeros(240), "field 'actions' must be 2-D"),
    ],
)
def test_shape_mismatch_names_the_file_and_the_field(field: str, value: np.ndarray, message: str) -> None:
    arrays = _arrays(make_dataset())
    arrays[field] = value
    with pytest.raises(PrefMoEError, match=f"^bad.hdf5: {message}"):
        OfflineDataset(**arrays, source="bad.hdf5")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("field", ["observations", "actions", "rewards", "next_observations"])
def test_non_finite_values_name_the_field_and_row(field: str, bad: float) -> None:
    arrays = _arrays(make_dataset())
    arrays[field][7] = bad
    message = f"bad.hdf5: field '{field}' holds .* non-finite values \\(first at row 7\\)"
    with pytest.raises(PrefMoEError, match=message):
        OfflineDataset(**arrays, source="bad.hdf5")


def test_integer_observations_are_a_dtype_error() -> None:
    arrays = _arrays(make_dataset())
    arrays["observations"] = arrays["observations"].astype(np.int64)
    with pytest.raises(PrefMoEError, match="field 'observations' must be floating point, got dtype int64"):
        OfflineDataset(**arrays, source="bad.hdf5")


def test_non_binary_terminals_are_a_dtype_error() -> None:
    arrays = _arrays(make_dataset())
    arrays["terminals"] = arrays["terminals"].astype(np.float32) * 2
    with pytest.raises(PrefMoEError, match="field 'terminals' must be boolean"):
        OfflineDataset(**arrays, source="bad.hdf5")


def test_float64_and_01_flags_are_converted() -> None:
    arrays = _arrays(make_dataset())
    arrays["rewards"] = arrays["rewards"].astype(np.float64)
    arrays["timeouts"] = arrays["timeouts"].astype(np.float32)
    ds = OfflineDataset(**arrays)
    assert ds.rewards.dtype == np.float32
    assert ds.timeouts.dtype == np.bool_


def test_empty_dataset_is_rejected() -> None:
    with pytest.raises(PrefMoEError, match="holds no transitions"):
        OfflineDataset(np.zeros((0, 3)), np.zeros((0, 1)), np.zeros(0), np.zeros((0, 3)), np.zeros(0, bool),
                       np.zeros(0, bool), source="empty.hdf5")


def test_infos_with_wrong_row_count_name_the_field() -> None:
    arrays = _arrays(make_dataset())
    with pytest.raises(PrefMoEError, match="bad.hdf5: field 'infos/success' has 3 rows"):
        OfflineDataset(**arrays, infos={"success": np.zeros(3)}, source="bad.hdf5")


def test_fingerprint_is_stable_and_ignores_metadata() -> None:
    a = make_dataset(seed=1)
    b = make_dataset(seed=1)
    b.metadata["recipe"] = "another"
    assert a.fingerprint() == b.fingerprint()
    assert len(a.fingerprint()) == 16


def test_fingerprint_changes_with_any_transition_field() -> None:
    base = make_dataset(seed=1)
    for field in ("rewards", "terminals"):
        arrays = _arrays(base)
        arrays[field][3] = 1 - arrays[field][3]
        assert OfflineDataset(**arrays).fingerprint() != base.fingerprint()


def test_with_rewards_keeps_transitions_and_merges_metadata() -> None:
    ds = make_dataset()
    relabeled = ds.with_rewards(np.zeros(len(ds)), {"reward_model": "mr"})
    assert relabeled.rewards.sum() == 0
    assert relabeled.observations is ds.observations
    assert relabeled.metadata == {"env_id": "Toy-v0", "reward_model": "mr"}
    assert ds.rewards.sum() != 0


def test_the_repr_shows_sizes_task_and_source_not_the_arrays() -> None:
    ds = make_dataset(n_episodes=6, length=40)
    ds.metadata["task"] = "hopper-medium-replay"
    ds.infos["success"] = np.zeros(ds.n_transitions, bool)
    assert repr(ds) == ("OfflineDataset(toy: 240 transitions in 6 episodes, obs_dim 5, act_dim 2, "
                        "task hopper-medium-replay, infos success)")


def test_the_repr_names_the_first_infos_and_counts_the_rest() -> None:
    ds = make_dataset(n_episodes=2, length=5)
    for name in "abcdefg":
        ds.infos[name] = np.zeros(ds.n_transitions)
    assert repr(ds).endswith("infos a, b, c, d, e (+2 more))")
