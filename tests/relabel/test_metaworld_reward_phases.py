"""benchmarks/metaworld_reward_phases.py: which steps of a MetaWorld dataset fall in which phase and whose action
each step holds, the phases' z-scored means, the discounted reward to go, a policy's rollout rows, and an IQL run's
critics read back from its checkpoint."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
import torch

from prefmoe.checkpoint import load_checkpoint
from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.hdf5 import save_hdf5
from prefmoe.data.locate import load_dataset
from prefmoe.envs.tasks import get_task
from prefmoe.rl.config import IQLConfig
from prefmoe.rl.networks import GaussianActor, TwinQ, ValueFunction
from prefmoe.rl.policy_run import train_policy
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
    means = phases.phase_means(phases.zscored(rewards, masks), masks)
    kept = rewards[np.any(np.stack(list(masks.values())), axis=0)]
    assert means["success"] == pytest.approx((1.0 - kept.mean()) / kept.std())
    assert means["approach"] == pytest.approx(means["random"]) and means["approach"] < 0
    assert np.isnan(means["noisy fail"])
    with pytest.raises(SystemExit, match="constant"):
        phases.zscored(np.ones(len(data)), masks)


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


def test_action_sources_split_every_step_by_where_its_action_came_from(phases: ModuleType) -> None:
    data = _dataset([12, None, None], [0.0, 1.0, 0.5])
    random_action = np.zeros(len(data), bool)
    random_action[LENGTH : 2 * LENGTH] = True  # every step of the random episode
    random_action[2 * LENGTH + 3 : 2 * LENGTH + 7] = True  # four steps of the scripted eps-0.5 episode
    data.infos["random_action"] = random_action
    sources = phases.action_sources(data)
    assert [int(m.sum()) for m in sources.values()] == [LENGTH + LENGTH - 4, 4, LENGTH]
    assert np.stack(list(sources.values())).sum(axis=0).tolist() == [1] * len(data)
    assert sources["random action, scripted episode"][2 * LENGTH + 3 : 2 * LENGTH + 7].all()
    del data.infos["random_action"]
    with pytest.raises(SystemExit, match="infos/random_action"):
        phases.action_sources(data)


def test_critic_values_read_a_run_with_the_normalization_it_trained_with(phases: ModuleType, tmp_path: Path) -> None:
    data = make_dataset(n_episodes=4, length=LENGTH, obs_dim=39, act_dim=4, terminate_every=10**6)
    data.observations[:] += 3.0  # far from zero mean, so a missing normalization would show
    path = save_hdf5(data, tmp_path / "data.hdf5")
    config = IQLConfig(steps=400, batch_size=16, hidden_dim=16, eval_every=10**6, eval_episodes=1,
                       final_eval_episodes=1, checkpoint_every=50, log_every=50, device="cpu", compile=False,
                       max_weight=1.1, polyak=0.5)  # a low clip that some weights reach; a target that has moved
    train_policy(load_dataset(path), tmp_path / "run", config, get_task("button-press"), progress=False,
                 stop_after=60)
    loaded, values = phases.critic_values(tmp_path / "run")
    assert loaded.source == str(path) and values["v"].shape == (len(data),)
    state, meta = load_checkpoint(tmp_path / "run" / "checkpoints" / "latest")
    assert meta["step"] == 50
    algo = state["algo"]
    # recomputed from the checkpoint's tensors, with the run's own normalization as the actor stores it
    obs = ((torch.from_numpy(data.observations) - algo["actor"]["obs_mean"]) / algo["actor"]["obs_std"]).float()
    value = ValueFunction(39, 16, config.n_hidden, torch.Generator())
    value.load_state_dict(algo["value"])
    q, q_target = (TwinQ(39, 4, 16, config.n_hidden, torch.Generator()) for _ in range(2))
    q.load_state_dict(algo["q"])
    q_target.load_state_dict(algo["q_target"])
    obs_act = torch.cat([obs, torch.from_numpy(data.actions)], dim=1)
    with torch.no_grad():
        expected_v = value(obs).numpy()
        expected_adv = q_target(obs_act).amin(0).numpy() - expected_v
        online_adv = q(obs_act).amin(0).numpy() - expected_v
    np.testing.assert_allclose(values["v"], expected_v, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(values["adv"], expected_adv, rtol=1e-4, atol=1e-5)
    assert np.abs(online_adv - expected_adv).max() > 1e-3  # the online critic would give other advantages
    beta = json.loads((tmp_path / "run" / "config.json").read_text())["config"]["beta"]  # the task's, resolved
    np.testing.assert_allclose(values["w"], np.minimum(np.exp(beta * expected_adv), 1.1), rtol=1e-4)
    assert 0 < values["clipped"].mean() < 1 and np.all(values["w"][values["clipped"]] == np.float32(1.1))
    with pytest.raises(SystemExit, match="not a policy run"):
        phases.critic_values(tmp_path)  # a folder that is no run
    save_hdf5(data.with_rewards(np.zeros(len(data))), path)  # the file the run names, rewritten
    with pytest.raises(SystemExit, match="fingerprint differs"):
        phases.critic_values(tmp_path / "run")
    shutil.rmtree(tmp_path / "run" / "checkpoints")  # a run whose checkpoint was not kept
    with pytest.raises(SystemExit, match="no IQL checkpoint"):
        phases.critic_values(tmp_path / "run")


def test_critic_values_refuse_a_run_without_critics(phases: ModuleType, tmp_path: Path) -> None:
    data = make_dataset(n_episodes=2, length=LENGTH, obs_dim=39, act_dim=4, terminate_every=10**6)
    path = save_hdf5(data, tmp_path / "data.hdf5")
    config = IQLConfig(algo="bc", steps=400, batch_size=16, hidden_dim=16, eval_every=10**6, eval_episodes=1,
                       final_eval_episodes=1, checkpoint_every=20, log_every=20, device="cpu", compile=False)
    train_policy(load_dataset(path), tmp_path / "bc", config, get_task("button-press"), progress=False,
                 stop_after=30)
    with pytest.raises(SystemExit, match="a bc run, which has no critics"):
        phases.critic_values(tmp_path / "bc")


def test_source_means_split_a_phase_by_the_action_a_step_holds(phases: ModuleType) -> None:
    data = _dataset([10, None], [0.5, 1.0])  # a scripted episode succeeding at step 10, a random one
    random_action = np.zeros(len(data), bool)
    random_action[[2, 3, 12]] = True  # two approach steps and one success step took a random action
    random_action[LENGTH:] = True
    data.infos["random_action"] = random_action
    masks, sources = phases.phase_masks(data, skip=0), phases.action_sources(data)
    values = np.where(random_action, 1.0, 0.0)  # pays exactly the random actions
    z = (values - values.mean()) / values.std()  # every step is kept (skip 0)
    means = phases.source_means(phases.zscored(values, masks), masks, sources)
    assert means["approach"] == pytest.approx((z[0], z[2]))
    assert means["success"] == pytest.approx((z[10], z[12]))
    assert means["approach"][1] > means["approach"][0]
    assert np.isnan(means["noisy fail"][0]) and np.isnan(means["noisy fail"][1])  # no failing scripted episode


def test_action_size_line_compares_the_sources_and_the_task_s_taste_for_effort(phases: ModuleType) -> None:
    data = _dataset([None, None], [0.0, 1.0])  # a scripted episode (no random action in it), a random one
    data.infos["random_action"] = np.repeat([False, True], LENGTH)
    data.actions[:LENGTH] *= 2.0  # the scripted actions the larger ones
    data.rewards[:] = np.square(data.actions).sum(axis=1)  # a source file: its rewards are the task's; effort pays
    line = phases.action_size_line(data, phases.action_sources(data))
    big, small = (float(np.square(data.actions[s]).sum(axis=1).mean()) for s in (slice(0, LENGTH), slice(LENGTH, None)))
    assert f"scripted action {big:.2f}" in line and f"random episode {small:.2f}" in line and big > small
    assert "with low energy -1.00" in line
    data.metadata["relabel"] = {"readout": "last"}  # a relabel without infos/true_reward: no task reward to read
    assert "correlation" not in phases.action_size_line(data, phases.action_sources(data))
