"""--tensorboard and --wandb on the training commands (W&B through a fake module: it is never required)."""

from __future__ import annotations

import sys
from pathlib import Path

from prefmoe.cli.main import main
from tests.training.test_scalar_log import fake_wandb_module


def _train(hopper_file: Path, out: Path, *extra: str) -> list[str]:
    return ["policy", "train", "--dataset", str(hopper_file), "--out", str(out), "--preset", "smoke", "--steps",
            "100", "--final-episodes", "1", "--eval-episodes", "1", "--device", "cpu", "--quiet", *extra]


def test_policy_train_with_tensorboard_writes_event_files_in_the_run(hopper_file, tmp_path) -> None:
    assert main(_train(hopper_file, tmp_path / "run", "--tensorboard")) == 0
    assert list((tmp_path / "run" / "tensorboard").glob("events.out.tfevents.*"))


def test_policy_train_with_wandb_logs_losses_and_evaluations_and_finishes(hopper_file, tmp_path,
                                                                          monkeypatch) -> None:
    inits = fake_wandb_module(monkeypatch)
    assert main(_train(hopper_file, tmp_path / "run", "--wandb", "--wandb-project", "p")) == 0
    (init,) = inits
    assert init["project"] == "p" and init["name"] == "run" and init["config"]["steps"] == 100
    logged = init["run"].logged
    assert any("losses/q" in row and row["step"] == 50 for row in logged)
    assert any("eval/score" in row for row in logged) and init["run"].finished


def test_several_seeds_log_to_one_wandb_run_under_their_seed(hopper_file, tmp_path, monkeypatch) -> None:
    inits = fake_wandb_module(monkeypatch)
    assert main(_train(hopper_file, tmp_path / "runs", "--seeds", "0", "1", "--wandb")) == 0
    keys = {k for row in inits[0]["run"].logged for k in row}
    assert {"seed0/losses/q", "seed1/losses/q", "seed0/step"} <= keys


def test_wandb_without_the_package_is_a_one_line_error(hopper_file, tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "wandb", None)
    assert main(_train(hopper_file, tmp_path / "run", "--wandb")) == 2
    err = capsys.readouterr().err
    assert "needs the wandb package" in err and err.count("\n") == 1
