"""Every run-type mix-up of the commands that read a run ends in one line naming the folder's kind and the command."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

from prefmoe.cli.main import main
from prefmoe.experiments.pipeline import PipelineConfig
from prefmoe.rl.config import preset_config
from prefmoe.rl.policy_run import train_policy
from prefmoe.training.run import train_reward_model
from tests.cli.conftest import write_toy_files
from tests.rl.conftest import hopper_random_dataset


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A finished reward-model run, a finished policy run, a pipeline folder holding both, and a sweep folder."""
    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("runs")
    data, pool = write_toy_files(tmp)
    train_reward_model(data, pool, model="mr", preset="smoke", out=tmp / "reward", device="cpu",
                       train_overrides={"epochs": 1})
    train_policy(hopper_random_dataset(300), tmp / "policy", preset_config("smoke", algo="bc", steps=5,
                                                                          final_eval_episodes=1, device="cpu"),
                 progress=False, eval_max_steps=5)
    pipeline = tmp / "pipeline"
    pipeline.mkdir()
    (pipeline / "config.json").write_text(json.dumps(PipelineConfig(model="mr").to_dict()))
    shutil.copytree(tmp / "reward", pipeline / "reward")
    shutil.copytree(tmp / "policy", pipeline / "policy")
    sweep = tmp / "sweep"
    (sweep / "results").mkdir(parents=True)
    (sweep / "spec.json").write_text("{}")
    return {"data": data, "pool": pool, "reward": tmp / "reward", "policy": tmp / "policy",
            "pipeline": pipeline, "sweep": sweep}


def _one_line(capsys: pytest.CaptureFixture[str], code: int) -> str:
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("prefmoe: error:") and err.count("\n") == 1 and "Traceback" not in err
    return err


def _reward_commands(runs: dict[str, Path], run: Path, tmp: Path) -> list[list[str]]:
    return [["reward", "eval", str(run), "--labels", str(runs["pool"])],
            ["relabel", str(run), "--dataset", str(runs["data"]), "--out", str(tmp / "r.hdf5")],
            ["reward", "inspect", str(run), "--dataset", str(runs["data"])]]


def test_policy_eval_of_a_reward_model_run_names_it_and_the_reward_commands(runs, capsys) -> None:
    err = _one_line(capsys, main(["policy", "eval", str(runs["reward"])]))
    assert f"{runs['reward']}: is a reward-model run" in err and f"prefmoe reward eval {runs['reward']}" in err


@pytest.mark.parametrize("command", [0, 1, 2], ids=["reward eval", "relabel", "reward inspect"])
def test_reward_commands_on_a_policy_run_name_it_and_policy_eval(runs, tmp_path, capsys, command) -> None:
    err = _one_line(capsys, main(_reward_commands(runs, runs["policy"], tmp_path)[command]))
    assert f"{runs['policy']}: is a policy run" in err and f"`prefmoe policy eval {runs['policy']}`" in err


@pytest.mark.parametrize("command", [0, 1, 2], ids=["reward eval", "relabel", "reward inspect"])
def test_reward_commands_on_a_sweep_folder_point_at_report(runs, tmp_path, capsys, command) -> None:
    err = _one_line(capsys, main(_reward_commands(runs, runs["sweep"], tmp_path)[command]))
    assert "is a sweep folder" in err and f"prefmoe report {runs['sweep']}" in err


def test_policy_eval_of_a_sweep_folder_points_at_report(runs, capsys) -> None:
    assert "is a sweep folder" in _one_line(capsys, main(["policy", "eval", str(runs["sweep"])]))


def test_policy_eval_of_a_folder_of_seeds_names_one_seed(runs, tmp_path, capsys) -> None:
    shutil.copytree(runs["policy"], tmp_path / "seeds" / "seed0")
    err = _one_line(capsys, main(["policy", "eval", str(tmp_path / "seeds")]))
    assert "holds the policy runs seed0" in err and f"prefmoe policy eval {tmp_path / 'seeds' / 'seed0'}" in err


def test_policy_eval_of_a_pipeline_folder_evaluates_its_policy_run(runs, capsys) -> None:
    assert main(["policy", "eval", str(runs["pipeline"]), "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["algo"] == "bc"
    assert f"using its policy run {runs['pipeline'] / 'policy'}" in captured.err


def test_reward_eval_of_a_pipeline_folder_evaluates_its_reward_model(runs, capsys) -> None:
    assert main(["reward", "eval", str(runs["pipeline"]), "--labels", str(runs["pool"]), "--json",
                 "--shuffles", "0"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["model"] == "mr" and "using its reward run" in captured.err


def test_policy_train_into_a_reward_model_run_is_refused(runs, capsys) -> None:
    code = main(["policy", "train", "--dataset", str(runs["data"]), "--out", str(runs["reward"]), "--task",
                 "hopper-medium-replay"])
    assert "not a policy run" in _one_line(capsys, code)
