"""Dataset summaries: sizes, returns, scores, success rates, recipe metadata, task inference."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.hdf5 import load_hdf5, save_hdf5
from prefmoe.data.locate import cache_path
from prefmoe.data.summary import infer_task, summarize
from prefmoe.envs.tasks import get_task
from tests.conftest import make_dataset


def _with(ds: OfflineDataset, **metadata: object) -> OfflineDataset:
    ds.metadata.update(metadata)
    return ds


def test_sizes_and_returns() -> None:
    ds = make_dataset(n_episodes=6, length=40)
    s = summarize(ds)
    returns = ds.episode_returns()
    assert (s["n_transitions"], s["n_episodes"], s["obs_dim"], s["act_dim"]) == (240, 6, 5, 2)
    assert s["return_mean"] == pytest.approx(returns.mean())
    assert s["return_std"] == pytest.approx(returns.std())
    assert (s["return_min"], s["return_max"]) == (pytest.approx(returns.min()), pytest.approx(returns.max()))
    assert (s["episode_length_mean"], s["episode_length_min"], s["episode_length_max"]) == (40.0, 40, 40)
    assert s["terminal_fraction"] == pytest.approx(2 / 6)
    assert (s["n_terminals"], s["n_timeouts"], s["n_terminals_run_on"]) == (2, 4, 0)
    assert s["fingerprint"] == ds.fingerprint()
    assert s["env_id"] == "Toy-v0"


def test_terminals_inside_episodes_are_counted_apart() -> None:
    ds = make_dataset(n_episodes=2, length=10, terminate_every=5)  # two timeouts, no terminal ends
    terminals = ds.terminals.copy()
    terminals[[3, 4, 15]] = True  # the trajectory runs on past them (D4RL's AntMaze goal steps)
    s = summarize(OfflineDataset(ds.observations, ds.actions, ds.rewards, ds.next_observations, terminals,
                                 ds.timeouts))
    assert (s["n_episodes"], s["n_terminals"], s["n_terminals_run_on"], s["terminal_fraction"]) == (2, 3, 3, 0.0)


def test_summary_is_json_serializable() -> None:
    s = summarize(_with(make_dataset(), evals=[[1, np.float32(2.0)]], recipe="r"))
    assert json.loads(json.dumps(s))["metadata"]["evals"] == [[1, 2.0]]


def test_unknown_task_has_no_scores() -> None:
    s = summarize(make_dataset())
    assert s["task"] is None and s["normalized_score_mean"] is None and s["success_rate"] is None


def test_normalized_scores_use_d4rl_reference_returns() -> None:
    ds = make_dataset()
    task = get_task("hopper-medium-replay")
    s = summarize(ds, task)
    scores = [task.normalized_score(r) for r in ds.episode_returns()]
    assert s["task"] == "hopper-medium-replay"
    assert s["metric"] == "normalized_score"
    assert s["normalized_score_mean"] == pytest.approx(np.mean(scores))
    assert s["normalized_score_min"] == pytest.approx(min(scores))
    assert s["normalized_score_max"] == pytest.approx(max(scores))


def test_metaworld_success_rate_counts_episodes_with_any_success() -> None:
    ds = make_dataset(n_episodes=4, length=10)
    success = np.zeros(40)
    success[3] = 1.0  # episode 0
    success[25:27] = 1.0  # episode 2
    ds.infos["success"] = success
    s = summarize(ds, get_task("button-press"))
    assert s["success_rate"] == pytest.approx(0.5)
    assert s["n_successful_episodes"] == 2
    assert s["normalized_score_mean"] is None


def test_recipe_metadata_is_reported() -> None:
    ds = _with(make_dataset(), recipe="metaworld-scripted", behaviour_algorithm="scripted + noise",
               evals=[[10, 1.0]])
    s = summarize(ds)
    assert s["recipe"] == "metaworld-scripted"
    assert s["behaviour_algorithm"] == "scripted + noise"
    assert s["metadata"]["evals"] == [[10, 1.0]]


def test_task_inferred_from_metadata() -> None:
    assert infer_task(_with(make_dataset(), task="walker2d-medium-expert")).name == "walker2d-medium-expert"


def test_task_inferred_from_file_name(tmp_path: Path) -> None:
    path = save_hdf5(make_dataset(), tmp_path / "halfcheetah-medium-replay-v2.hdf5")
    assert summarize(load_hdf5(path))["task"] == "halfcheetah-medium-replay"


def test_task_inferred_from_a_cache_file_name(tmp_path: Path) -> None:
    path = save_hdf5(make_dataset(), cache_path(tmp_path, "drawer-close", "mw1", 0))
    assert infer_task(load_hdf5(path)).name == "drawer-close"


def test_task_inferred_from_a_metaworld_env_id() -> None:
    assert infer_task(_with(make_dataset(), env_id="window-close-v3")).name == "window-close"


def test_locomotion_env_id_alone_gives_scores_but_no_task() -> None:
    s = summarize(_with(make_dataset(), env_id="Hopper-v5"))
    assert s["task"] is None
    assert s["domain"] == "locomotion"
    assert s["normalized_score_mean"] is not None


def test_an_env_id_matches_its_tasks_whatever_its_case_in_summaries_training_and_crowds() -> None:
    from prefmoe.envs.tasks import tasks_of_env
    from prefmoe.prefs.criteria import dataset_domain
    from prefmoe.rl.policy_run import dataset_task

    assert [t.name for t in tasks_of_env("hopper-V5")] == [t.name for t in tasks_of_env("Hopper-v5")]
    assert {t.name for t in tasks_of_env("Hopper-v5")} >= {"hopper-medium-replay", "hopper-medium-expert"}
    assert tasks_of_env(None) == [] and tasks_of_env("Toy-v0") == []
    lower = _with(make_dataset(), env_id="hopper-v5")  # the summary's scoring used to match the case exactly
    assert summarize(lower)["normalized_score_mean"] is not None
    assert dataset_domain(lower) == "locomotion"
    with pytest.raises(Exception, match="several tasks"):
        dataset_task(lower)  # the same rule as `Hopper-v5`, not `unknown`
