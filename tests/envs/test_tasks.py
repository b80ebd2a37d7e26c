"""The task registry: the paper's 13 tasks, aliases, close matches, D4RL normalized scores."""

from __future__ import annotations

import json

import pytest

from prefmoe.envs.tasks import (
    ANTMAZE,
    LOCOMOTION,
    METAWORLD,
    NORMALIZED_SCORE,
    SUCCESS_RATE,
    TASKS,
    get_task,
    list_tasks,
)
from prefmoe.errors import PrefMoEError

PAPER_TASKS = {
    "halfcheetah-medium-expert", "halfcheetah-medium-replay", "walker2d-medium-expert", "walker2d-medium-replay",
    "hopper-medium-expert", "hopper-medium-replay", "antmaze-medium-play", "antmaze-large-play",
    "button-press", "door-open", "drawer-close", "window-close", "sweep-into",
}


def test_registry_holds_the_papers_13_tasks() -> None:
    assert {t.name for t in list_tasks(paper_only=True)} == PAPER_TASKS


def test_registry_also_holds_the_other_d4rl_locomotion_variants() -> None:
    for robot in ("halfcheetah", "hopper", "walker2d"):
        for kind in ("medium", "expert", "random"):
            task = get_task(f"{robot}-{kind}")
            assert task.dataset_kind == kind and not task.in_paper


def test_domains_metrics_and_horizons() -> None:
    for task in TASKS.values():
        if task.domain == METAWORLD:
            assert (task.metric, task.horizon) == (SUCCESS_RATE, 500)
            assert task.env_id == f"{task.name}-v3"
        else:
            assert (task.metric, task.horizon) == (NORMALIZED_SCORE, 1000)
            assert task.ref_min_score is not None and task.ref_max_score is not None


def test_d4rl_reference_scores() -> None:
    hopper = get_task("hopper-medium-replay")
    assert (hopper.ref_min_score, hopper.ref_max_score) == (-20.272305, 3234.3)
    cheetah = get_task("halfcheetah-medium-expert")
    assert (cheetah.ref_min_score, cheetah.ref_max_score) == (-280.178953, 12135.0)
    walker = get_task("walker2d-medium-expert")
    assert (walker.ref_min_score, walker.ref_max_score) == (1.629008, 4592.3)


def test_normalized_score_is_0_at_random_and_100_at_expert() -> None:
    task = get_task("hopper-medium-replay")
    assert task.normalized_score(-20.272305) == pytest.approx(0.0)
    assert task.normalized_score(3234.3) == pytest.approx(100.0)
    assert task.normalized_score(1627.0) == pytest.approx(100 * (1627.0 + 20.272305) / (3234.3 + 20.272305))


def test_antmaze_normalized_score_is_percent_success() -> None:
    assert get_task("antmaze-large-play").normalized_score(1.0) == pytest.approx(100.0)


def test_metaworld_has_no_normalized_score() -> None:
    with pytest.raises(PrefMoEError, match="button-press: no D4RL reference scores"):
        get_task("button-press").normalized_score(1.0)


def test_iql_defaults_differ_for_antmaze() -> None:
    assert (get_task("hopper-medium-replay").iql.expectile, get_task("hopper-medium-replay").iql.beta) == (0.7, 3.0)
    antmaze = get_task("antmaze-medium-play").iql
    assert (antmaze.expectile, antmaze.beta, antmaze.reward_transform) == (0.9, 10.0, "minus_one")


def test_aliases_and_case_resolve() -> None:
    assert get_task("hopper-medium-replay-v2").name == "hopper-medium-replay"
    assert get_task("button-press-v3").name == "button-press"
    assert get_task("metaworld-door-open").name == "door-open"
    assert get_task("  Hopper-Medium-Replay ").name == "hopper-medium-replay"


def test_unknown_name_lists_close_matches() -> None:
    with pytest.raises(PrefMoEError, match=r"unknown task 'hoper-medium-replay'; did you mean hopper-medium-replay"):
        get_task("hoper-medium-replay")


def test_close_match_on_an_alias_suggests_the_task_name() -> None:
    with pytest.raises(PrefMoEError) as info:
        get_task("button-press-v2")
    assert "button-press" in str(info.value)
    assert "button-press-v3" not in str(info.value)


def test_unrelated_name_has_no_suggestion() -> None:
    with pytest.raises(PrefMoEError) as info:
        get_task("zzzzzz")
    assert "did you mean" not in str(info.value) and "prefmoe tasks" in str(info.value)


def test_antmaze_tasks_have_the_antmaze_builder() -> None:
    for name in ("antmaze-medium-play", "antmaze-large-play"):
        task = get_task(name)
        assert task.domain == ANTMAZE and task.builder == "antmaze"


def test_locomotion_and_metaworld_have_builders() -> None:
    assert get_task("hopper-medium-replay").builder == LOCOMOTION
    assert get_task("sweep-into").builder == METAWORLD


def test_to_json_is_serializable_with_the_documented_keys() -> None:
    for task in TASKS.values():
        data = json.loads(json.dumps(task.to_json()))
        assert {"name", "domain", "env_id", "metric", "horizon"} <= set(data)
        assert isinstance(data["aliases"], list)


def test_env_ids_exist_in_the_installed_environment_packages() -> None:
    import gymnasium as gym
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    gym_ids = {t.env_id for t in TASKS.values() if t.domain in (LOCOMOTION, ANTMAZE)}
    assert all(env_id in gym.registry for env_id in gym_ids)
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    assert {t.env_id for t in TASKS.values() if t.domain == METAWORLD} <= set(ALL_V3_ENVIRONMENTS)
    assert all(gym.spec(t.env_id).max_episode_steps == t.horizon for t in TASKS.values() if t.domain == LOCOMOTION)
