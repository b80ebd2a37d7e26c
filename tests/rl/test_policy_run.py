from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from prefmoe.checkpoint import load_checkpoint
from prefmoe.data.dataset import OfflineDataset
from prefmoe.envs.tasks import get_task
from prefmoe.errors import PrefMoEError
from prefmoe.rl.config import IQLConfig, preset_config, resolve_config
from prefmoe.rl.policy_run import dataset_task, evaluate_run, run_status, train_policy

TINY = IQLConfig(steps=200, batch_size=64, hidden_dim=32, eval_every=100, eval_episodes=1, final_eval_episodes=2,
                 checkpoint_every=50, log_every=25, device="cpu")
EVAL_STEPS = 40


def _train(ds: OfflineDataset, out: Path, config: IQLConfig = TINY, **kw: object) -> dict:
    return train_policy(ds, out, config, progress=False, eval_max_steps=EVAL_STEPS, **kw)


def test_tiny_iql_run_writes_a_self_describing_run_dir(hopper_dataset: OfflineDataset, tmp_path: Path) -> None:
    result = _train(hopper_dataset, tmp_path / "run")
    run = tmp_path / "run"
    for name in ("config.json", "metrics.csv", "result.json", "policy.json", "policy.safetensors",
                 "checkpoints/latest.json", "checkpoints/latest.safetensors"):
        assert (run / name).exists(), name
    config = json.loads((run / "config.json").read_text())
    assert config["task"] == "hopper-medium-replay" and config["config"]["expectile"] == 0.7
    assert config["reward_scaling"]["name"] == "corl"
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows if r["kind"] == "train"] == [25, 50, 75, 100, 125, 150, 175, 200]
    assert [(int(r["step"]), r["kind"]) for r in rows if r["kind"] != "train"] == [(100, "eval"), (200, "final")]
    assert result["metric"] == "normalized_score" and result["episodes"] == 2 and result["step"] == 200
    assert len(result["returns"]) == 2 and result["ci95"][0] <= result["score"] <= result["ci95"][1]
    assert result["best"]["score"] == max(e["score"] for e in result["evaluations"])
    assert "optimistic" in result["best"]["note"]
    assert run_status(run)["state"] == "finished"


def test_resumed_run_is_bit_identical_to_an_uninterrupted_one(hopper_dataset: OfflineDataset,
                                                               tmp_path: Path) -> None:
    config = replace(TINY, steps=150, eval_every=0)
    full = _train(hopper_dataset, tmp_path / "full", config)
    partial = _train(hopper_dataset, tmp_path / "cut", config, stop_after=80)  # killed 30 updates after step 50
    assert partial == {"state": "interrupted", "step": 80, "steps": 150}
    status = run_status(tmp_path / "cut")
    assert {k: status[k] for k in ("state", "step", "steps")} == {"state": "interrupted", "step": 50, "steps": 150}
    assert status["wall_s"] > 0  # the training clock up to the checkpoint
    resumed = _train(hopper_dataset, tmp_path / "cut", config)
    a, _ = load_checkpoint(tmp_path / "full" / "checkpoints" / "latest")
    b, _ = load_checkpoint(tmp_path / "cut" / "checkpoints" / "latest")
    for net in ("actor", "q", "q_target", "value"):
        for key, value in a["algo"][net].items():
            assert torch.equal(value, b["algo"][net][key]), (net, key)
    assert resumed["returns"] == full["returns"]
    with (tmp_path / "cut" / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    steps = [int(r["step"]) for r in rows]
    assert steps == sorted(steps) and len(steps) == len(set(steps)) + 1  # one train and one final row at 150
    walls = [float(r["wall_s"]) for r in rows]  # one clock over both sessions: the second continues the first's
    assert walls == sorted(walls) and walls[-1] > status["wall_s"]


def test_rerunning_a_finished_run_returns_its_result_without_training(hopper_dataset: OfflineDataset,
                                                                      tmp_path: Path) -> None:
    first = _train(hopper_dataset, tmp_path / "run", replace(TINY, steps=30, eval_every=0))
    mtime = (tmp_path / "run" / "policy.safetensors").stat().st_mtime_ns
    again = _train(hopper_dataset, tmp_path / "run", replace(TINY, steps=30, eval_every=0))
    assert again == first
    assert (tmp_path / "run" / "policy.safetensors").stat().st_mtime_ns == mtime


def test_a_run_dir_with_other_settings_is_refused(hopper_dataset: OfflineDataset, tmp_path: Path) -> None:
    _train(hopper_dataset, tmp_path / "run", replace(TINY, steps=30, eval_every=0))
    with pytest.raises(PrefMoEError, match="other settings \\(config.steps 30 -> 40\\)"):
        _train(hopper_dataset, tmp_path / "run", replace(TINY, steps=40, eval_every=0))


def test_evaluating_a_finished_run_reproduces_its_final_score(hopper_dataset: OfflineDataset,
                                                              tmp_path: Path) -> None:
    result = _train(hopper_dataset, tmp_path / "run", replace(TINY, steps=30, eval_every=0))
    again = evaluate_run(tmp_path / "run", eval_max_steps=EVAL_STEPS)
    assert again["returns"] == result["returns"] and again["score"] == result["score"]
    assert again["best"] == result["best"]


def test_bc_runs_through_the_same_machinery(hopper_dataset: OfflineDataset, tmp_path: Path) -> None:
    result = _train(hopper_dataset, tmp_path / "bc", replace(TINY, algo="bc", steps=50, eval_every=0))
    assert result["algo"] == "bc" and result["episodes"] == 2
    with (tmp_path / "bc" / "metrics.csv").open() as f:
        assert "charts/action_mse" in next(csv.reader(f))


def test_task_comes_from_metadata_file_name_or_env_id(hopper_dataset: OfflineDataset) -> None:
    assert dataset_task(hopper_dataset).name == "hopper-medium-replay"
    by_env = hopper_dataset.with_rewards(hopper_dataset.rewards, {"task": None})
    assert dataset_task(by_env).env_id == "Hopper-v5"
    assert dataset_task(hopper_dataset, "walker2d-medium").name == "walker2d-medium"


def test_an_env_id_several_tasks_share_is_refused_rather_than_guessed(hopper_dataset: OfflineDataset) -> None:
    import dataclasses

    unnamed = dataclasses.replace(hopper_dataset.with_rewards(hopper_dataset.rewards, {"task": None}),
                                  source="/tmp/relabeled.hdf5")  # neither metadata nor file name names the task
    with pytest.raises(PrefMoEError, match=r"Hopper-v5.*several tasks.*hopper-medium-replay.*pass --task"):
        dataset_task(unnamed)
    metaworld = dataclasses.replace(unnamed, metadata={**unnamed.metadata, "env_id": "button-press-v3"})
    assert dataset_task(metaworld).name == "button-press"  # a MetaWorld env id names its task


def test_a_tasks_settings_at_a_preset_sit_between_the_preset_and_the_runs_own(monkeypatch) -> None:
    from prefmoe.rl import config as rl_config

    monkeypatch.setitem(rl_config.TASK_SETTINGS, "cpu", {"hopper-medium-replay": {"steps": 300_000, "polyak": 0.001}})
    assert preset_config("cpu", "hopper-medium-replay").steps == 300_000
    assert preset_config("cpu", "hopper-medium-replay", steps=None).polyak == 0.001  # None keeps the task's value
    assert preset_config("cpu", "hopper-medium-replay", steps=50).steps == 50  # the run's own setting wins
    assert preset_config("cpu", "hopper-medium-expert").steps == 100_000  # other tasks keep the preset's
    assert preset_config("paper", "hopper-medium-replay").steps == 1_000_000  # and other presets


def test_presets_resolve_task_dependent_evaluation() -> None:
    smoke = resolve_config(preset_config("smoke"), get_task("hopper-medium-replay"))
    assert (smoke.steps, smoke.eval_every, smoke.eval_episodes, smoke.final_eval_episodes) == (500, 250, 2, 2)
    cpu = resolve_config(preset_config("cpu"), get_task("button-press"))
    assert (cpu.steps, cpu.eval_every, cpu.eval_episodes, cpu.final_eval_episodes) == (100_000, 10_000, 10, 50)
    paper = resolve_config(preset_config("paper"), get_task("antmaze-large-play"))
    assert (paper.steps, paper.eval_every, paper.eval_episodes, paper.expectile, paper.beta) == (
        1_000_000, 100_000, 100, 0.9, 10.0)
    assert resolve_config(preset_config("paper"), get_task("hopper-medium")).eval_every == 5_000
