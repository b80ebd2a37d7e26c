"""MetaWorld builder: deterministic, spans failures to successes, D4RL layout with episode infos."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from prefmoe.data.build_metaworld import MetaWorldBuildConfig, build_metaworld, collect_metaworld, default_config
from prefmoe.data.hdf5 import load_hdf5
from prefmoe.errors import PrefMoEError


@pytest.fixture(scope="module")
def four_episodes() -> object:
    return collect_metaworld("button-press", default_config("button-press", episodes=4), seed=0, progress=False)


def test_four_episodes_hold_2000_transitions_with_timeouts_at_500(four_episodes) -> None:
    ds = four_episodes
    assert ds.n_transitions == 2000
    assert ds.n_episodes == 4
    assert np.flatnonzero(ds.timeouts).tolist() == [499, 999, 1499, 1999]
    assert not ds.terminals.any()


def test_four_episodes_include_a_success_and_a_failure(four_episodes) -> None:
    success = [four_episodes.infos["success"][four_episodes.episode_slice(i)].max() for i in range(4)]
    assert max(success) == 1.0 and min(success) == 0.0


def test_epsilon_is_graded_from_noisy_to_clean(four_episodes) -> None:
    eps = [float(four_episodes.infos["epsilon"][four_episodes.episode_slice(i)][0]) for i in range(4)]
    assert eps == sorted(eps, reverse=True)
    # half the episodes (collected first) are fully random, then epsilon falls from eps_max to 0
    assert eps[:2] == [1.0, 1.0] and eps[2] == pytest.approx(0.95) and eps[-1] == 0.0


def test_next_observations_follow_observations_within_an_episode(four_episodes) -> None:
    sl = four_episodes.episode_slice(1)
    np.testing.assert_array_equal(four_episodes.next_observations[sl][:-1], four_episodes.observations[sl][1:])


def test_goals_vary_across_episodes(four_episodes) -> None:
    goals = np.stack([four_episodes.infos["goal"][four_episodes.episode_slice(i)][0] for i in range(4)])
    assert len({tuple(g) for g in goals.round(6)}) > 1


def test_task_reward_info_equals_rewards(four_episodes) -> None:
    np.testing.assert_array_equal(four_episodes.infos["task_reward"], four_episodes.rewards)


def test_same_seed_gives_identical_arrays_and_other_seed_differs() -> None:
    config = MetaWorldBuildConfig(episodes=1, eps_max=0.5, eps_min=0.5)
    a = collect_metaworld("window-close", config, seed=3, progress=False)
    b = collect_metaworld("window-close", config, seed=3, progress=False)
    c = collect_metaworld("window-close", config, seed=4, progress=False)
    for name in ("observations", "actions", "rewards", "next_observations"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.actions, c.actions)


def test_written_file_carries_recipe_metadata(tmp_path: Path) -> None:
    config = MetaWorldBuildConfig(episodes=1)
    out = build_metaworld("door-open", tmp_path / "d.hdf5", config, seed=2, progress=False)
    ds = load_hdf5(out)
    assert ds.metadata["env_id"] == "door-open-v3"
    assert ds.metadata["seed"] == 2
    assert ds.metadata["builder_config"]["episodes"] == 1
    assert ds.metadata["recipe_id"] == config.recipe_id()
    for key in ("gymnasium_version", "behaviour_algorithm", "recipe", "prefmoe_version", "task"):
        assert key in ds.metadata
    assert list(tmp_path.iterdir()) == [out]


def test_recipe_id_changes_with_the_recipe() -> None:
    assert MetaWorldBuildConfig().recipe_id() != MetaWorldBuildConfig(eps_max=0.9).recipe_id()
    assert MetaWorldBuildConfig().recipe_id() == MetaWorldBuildConfig().recipe_id()


def test_drawer_close_preset_starts_with_fully_random_episodes() -> None:
    eps = default_config("drawer-close", episodes=10).epsilons()
    assert eps[:3].tolist() == [1.0, 1.0, 1.0]
    assert eps[-1] == 0.0


def test_build_killed_mid_way_keeps_the_previous_file_intact(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from prefmoe.data import build_metaworld as module

    out = tmp_path / "x.hdf5"
    out.write_bytes(b"previous")
    real_episode, calls = module._episode, []

    def dies_on_second_episode(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real_episode(*args, **kwargs)

    monkeypatch.setattr(module, "_episode", dies_on_second_episode)
    with pytest.raises(KeyboardInterrupt):
        module.build_metaworld("button-press", out, MetaWorldBuildConfig(episodes=2), progress=False)
    assert out.read_bytes() == b"previous"
    assert list(tmp_path.iterdir()) == [out]


def test_bad_config_and_non_metaworld_task_raise() -> None:
    with pytest.raises(PrefMoEError, match="eps_min"):
        MetaWorldBuildConfig(eps_min=0.5, eps_max=0.2)
    with pytest.raises(PrefMoEError, match="not a MetaWorld task"):
        default_config("hopper-medium")
