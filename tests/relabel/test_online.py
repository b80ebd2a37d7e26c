from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from prefmoe.data.dataset import OfflineDataset
from prefmoe.errors import PrefMoEError
from prefmoe.models.registry import build_model
from prefmoe.relabel.online import LearnedRewardWrapper
from prefmoe.relabel.relabel import relabel_rewards
from tests.relabel.relabel_fixtures import TINY

H = 6


def _rollout(env: LearnedRewardWrapper, episodes: int, steps: int, seed: int = 0):
    """Record (s, a, learned r, true r, done) over `episodes` episodes of at most `steps` steps."""
    rng = np.random.default_rng(seed)
    rows: dict[str, list] = {k: [] for k in ("obs", "act", "next", "r", "true", "term", "trunc")}
    for e in range(episodes):
        obs, _ = env.reset(seed=seed + e)
        for t in range(steps):
            a = rng.uniform(-1, 1, size=env.action_space.shape).astype(np.float32)
            nxt, r, term, trunc, info = env.step(a)
            trunc = trunc or t == steps - 1
            for k, v in zip(rows, (obs, a, nxt, r, info["true_reward"], term, trunc), strict=True):
                rows[k].append(v)
            obs = nxt
            if term or trunc:
                break
    return OfflineDataset(
        observations=np.array(rows["obs"], np.float32), actions=np.array(rows["act"], np.float32),
        rewards=np.array(rows["true"], np.float32), next_observations=np.array(rows["next"], np.float32),
        terminals=np.array(rows["term"]), timeouts=np.array(rows["trunc"]) & ~np.array(rows["term"]),
    ), np.array(rows["r"], np.float32)


@pytest.mark.parametrize(("name", "readout"), [("prefmoe", None), ("prefmoe", "last"), ("prefmoe", "window"),
                                               ("mr", None)])
def test_online_rewards_equal_relabeling_the_recorded_rollout(name: str, readout: str | None) -> None:
    env = gym.make("Hopper-v5")
    torch.manual_seed(0)
    net = build_model(name, TINY, env.observation_space.shape[0], env.action_space.shape[0]).eval()
    wrapped = LearnedRewardWrapper(env, net, H, readout=readout)
    ds, online = _rollout(wrapped, episodes=2, steps=15)
    assert ds.n_episodes == 2  # reset started a fresh window for the second episode
    np.testing.assert_allclose(online, relabel_rewards(net, ds, H, readout=readout), rtol=1e-5, atol=1e-6)
    assert not np.allclose(online, ds.rewards)  # the reward really was replaced
    env.close()


def test_wrapper_refuses_an_environment_of_other_dimensions() -> None:
    env = gym.make("Pendulum-v1")
    net = build_model("pt", TINY, 11, 3)
    with pytest.raises(PrefMoEError, match="observations"):
        LearnedRewardWrapper(env, net, H)
    env.close()


@pytest.mark.parametrize("readout", ["tiled", "covering", "window-full"])
def test_a_readout_that_reads_later_steps_is_refused_online(readout: str) -> None:
    env = gym.make("Hopper-v5")
    net = build_model("prefmoe", TINY, env.observation_space.shape[0], env.action_space.shape[0])
    with pytest.raises(PrefMoEError, match=f"readout '{readout}' reads steps after t"):
        LearnedRewardWrapper(env, net, H, readout=readout)
    env.close()
