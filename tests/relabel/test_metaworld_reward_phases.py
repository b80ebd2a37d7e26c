"""benchmarks/metaworld_reward_phases.py: which steps of a MetaWorld dataset fall in which phase, the phases'
z-scored means, the discounted reward to go, and a policy's rollout rows."""

from __future__ import annotations

from types import ModuleType

import numpy as np
import pytest
import torch

from prefmoe.data.dataset import OfflineDataset
from prefmoe.rl.networks import GaussianActor
from tests.conftest import load_benchmark, make_dataset

LENGTH = 20


@pytest.fixture(scope="module")
def phases() -> ModuleType:
    return load_benchmark("metaworld_reward_phases")


def _dataset(first_success: list[int | None], epsilon: list[float]) -> OfflineDataset:
    data = make_dataset(n_episodes=len(epsilon), length=LENGTH, terminate_every=10**6)
    success = np.zeros(len(data), np.float32)
    for e, first in enumerate(first_success):
        if first is not None:
            success[e * LENGTH + first : (e + 1) * LENGTH] = 1.0
    data.infos["success"] = success
    data.infos["epsilon"] = np.repeat(np.asarray(epsilon, np.float32), LENGTH)
    return data


def test_phase_masks_split_each_episode_by_its_first_success(phases: ModuleType) -> None:
    # scripted and successful from step 12, random, scripted but failing, successful from 5, successful from 0
    data = _dataset([12, None, None, 5, 0], [0.0, 1.0, 0.5, 0.3, 0.1])
    masks = phases.phase_masks(data, skip=2)
    counts = {name: int(mask.sum()) for name, mask in masks.items()}
    # approach: steps 2-11 of episode 0 and 2-4 of episode 3 (episode 4 succeeds before the skipped steps end)
    assert counts == {"approach": 10 + 3, "success": 8 + 15 + 18, "random": 18, "noisy fail": 18}
    assert masks["approach"][2 : 12].all() and not masks["approach"][12]
    assert not np.any(np.stack(list(masks.values()))[:, [0, 1, LENGTH, LENGTH + 1]])  # skipped starts
    assert np.stack(list(masks.values())).sum(axis=0).max() == 1  # no step in two phases


def test_phase_means_are_z_scored_and_nan_for_an_empty_phase(phases: ModuleType) -> None:
    data = _dataset([10, None], [0.0, 1.0])  # no failing scripted episode
    masks = phases.phase_masks(data, skip=0)
    rewards = np.where(data.infos["success"] > 0, 1.0, 0.0)
    means = phases.phase_means(rewards, masks)
    kept = rewards[np.any(np.stack(list(masks.values())), axis=0)]
    assert means["success"] == pytest.approx((1.0 - kept.mean()) / kept.std())
    assert means["approach"] == pytest.approx(means["random"]) and means["approach"] < 0
    assert np.isnan(means["noisy fail"])
    with pytest.raises(SystemExit, match="constant"):
        phases.phase_means(np.ones(len(data)), masks)


def test_a_dataset_without_success_infos_is_refused(phases: ModuleType) -> None:
    with pytest.raises(SystemExit, match="infos/success"):
        phases.phase_masks(make_dataset(), skip=0)


def test_reward_to_go_discounts_within_each_episode(phases: ModuleType) -> None:
    data = _dataset([None, None], [1.0, 1.0])
    rewards = np.zeros(len(data))
    rewards[LENGTH - 1] = 1.0  # the last step of episode 0
    rewards[LENGTH] = 5.0  # the first step of episode 1: no part of episode 0's future
    to_go = phases.reward_to_go(rewards, data, gamma=0.5)
    assert to_go[LENGTH - 1] == 1.0 and to_go[LENGTH - 3] == pytest.approx(0.25) and to_go[LENGTH] == 5.0
    assert to_go[LENGTH + 1 :].max() == 0.0


def test_rollout_rows_report_each_episode_of_a_policy(phases: ModuleType) -> None:
    actor = GaussianActor(39, 4, 8, 1, torch.Generator().manual_seed(0))
    rows = phases.rollout_rows(actor, "button-press", episodes=2, seed=5)
    assert len(rows) == 2 and all(row.startswith(f"| {i} | ") and row.count("|") == 7 for i, row in enumerate(rows))
    start, end = rows[0].split(" | ")[2:4]
    assert start != end  # an untrained actor's constant-ish action still moves the hand
