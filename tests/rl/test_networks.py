from __future__ import annotations

import numpy as np
import pytest
import torch

from prefmoe.errors import PrefMoEError
from prefmoe.rl.networks import GaussianActor, TwinQ


@pytest.fixture
def actor() -> GaussianActor:
    actor = GaussianActor(5, 2, 8, 1, torch.Generator().manual_seed(0))
    actor.obs_mean.fill_(0.5)
    actor.obs_std.fill_(2.0)
    return actor


def test_predict_of_one_observation_is_the_policy_mean_of_the_raw_observation(actor) -> None:
    obs = np.arange(5, dtype=np.float64)
    action, state = actor.predict(obs)
    expected = actor.act(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))[0].numpy()
    assert action.shape == (2,) and action.dtype == np.float32 and state is None
    np.testing.assert_array_equal(action, expected)


def test_predict_of_a_batch_gives_one_action_per_row(actor) -> None:
    obs = np.random.default_rng(0).normal(size=(3, 5))
    actions, _ = actor.predict(obs)
    np.testing.assert_allclose(actions, np.stack([actor.predict(o)[0] for o in obs]), rtol=1e-6, atol=1e-7)


def test_predict_refuses_observations_of_the_wrong_size(actor) -> None:
    with pytest.raises(PrefMoEError, match=r"expected observations of shape \(5,\) or \(B, 5\), got \(4,\)"):
        actor.predict(np.zeros(4))


def test_predict_offers_only_the_deterministic_action(actor) -> None:
    with pytest.raises(PrefMoEError, match="only deterministic=True"):
        actor.predict(np.zeros(5), deterministic=False)


def test_the_twin_q_keeps_the_parameter_layout_that_policy_checkpoints_hold() -> None:
    q = TwinQ(5, 2, 8, 2, torch.Generator().manual_seed(0))  # weight (E, in, out), bias (E, 1, out)
    assert {k: tuple(v.shape) for k, v in q.state_dict().items()} == {
        "layers.0.weight": (2, 7, 8), "layers.0.bias": (2, 1, 8), "layers.1.weight": (2, 8, 8),
        "layers.1.bias": (2, 1, 8), "layers.2.weight": (2, 8, 1), "layers.2.bias": (2, 1, 1)}
    again = TwinQ(5, 2, 8, 2, torch.Generator().manual_seed(0))
    assert all(torch.equal(a, b) for a, b in zip(q.state_dict().values(), again.state_dict().values(), strict=True))
