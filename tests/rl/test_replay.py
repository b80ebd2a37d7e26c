from __future__ import annotations

import numpy as np
import torch

from prefmoe.rl.replay import STD_EPS, TransitionBuffer, observation_stats
from tests.conftest import make_dataset


def test_done_flags_are_terminals_only_not_timeouts() -> None:
    ds = make_dataset(n_episodes=6, length=10, terminate_every=3)
    buffer = TransitionBuffer.from_dataset(ds, ds.rewards, *observation_stats(ds, False))
    dones = buffer.data[:, -1].numpy().astype(bool)
    assert np.array_equal(dones, ds.terminals)
    assert ds.timeouts.any() and not dones[ds.timeouts].any()


def test_batch_fields_line_up_with_the_dataset_rows() -> None:
    ds = make_dataset(n_episodes=2, length=10)
    buffer = TransitionBuffer.from_dataset(ds, ds.rewards * 2, *observation_stats(ds, False))
    gen = torch.Generator().manual_seed(0)
    batch = buffer.sample(8, gen)
    row = int(np.flatnonzero((ds.actions == batch.actions[0].numpy()).all(1))[0])
    np.testing.assert_allclose(batch.obs[0].numpy(), ds.observations[row])
    np.testing.assert_allclose(batch.next_obs[0].numpy(), ds.next_observations[row])
    assert batch.rewards[0].item() == np.float32(ds.rewards[row] * 2)
    np.testing.assert_allclose(batch.obs_act[0].numpy(), np.concatenate([ds.observations[row], ds.actions[row]]))


def test_sampling_is_reproducible_from_the_generator_seed() -> None:
    ds = make_dataset()
    buffer = TransitionBuffer.from_dataset(ds, ds.rewards, *observation_stats(ds, True))
    a = buffer.sample(16, torch.Generator().manual_seed(5)).obs
    b = buffer.sample(16, torch.Generator().manual_seed(5)).obs
    c = buffer.sample(16, torch.Generator().manual_seed(6)).obs
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_normalized_observations_have_zero_mean_and_unit_scale() -> None:
    ds = make_dataset(n_episodes=10, length=50)
    mean, std = observation_stats(ds, True)
    buffer = TransitionBuffer.from_dataset(ds, ds.rewards, mean, std)
    obs = buffer.data[:, : ds.obs_dim]
    assert obs.mean(0).abs().max().item() < 1e-4
    assert (obs.std(0) - 1).abs().max().item() < 0.01 + STD_EPS


def test_all_rows_are_every_transition_in_the_dataset_s_order() -> None:
    ds = make_dataset(n_episodes=3, length=10, terminate_every=2)
    mean, std = observation_stats(ds, True)
    batch = TransitionBuffer.from_dataset(ds, ds.rewards * 3, mean, std).all_rows()
    assert batch.obs.shape == (len(ds), ds.obs_dim) and batch.dones.shape == (len(ds),)
    np.testing.assert_allclose(batch.obs.numpy(), (ds.observations - mean) / std, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(batch.next_obs.numpy(), (ds.next_observations - mean) / std, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(batch.actions.numpy(), ds.actions)
    np.testing.assert_allclose(batch.rewards.numpy(), ds.rewards * 3, rtol=1e-6)
    assert np.array_equal(batch.dones.numpy().astype(bool), ds.terminals)
