"""What the commands show while they run: no bars off a terminal, lines instead, and how to resume after Ctrl-C."""

from __future__ import annotations

from pathlib import Path

import prefmoe.rl.iql
import prefmoe.training.run
from prefmoe.cli import policy as policy_cli
from prefmoe.cli.main import main
from prefmoe.rl.policy_run import train_policies
from tests.training.test_trainer import Interrupt

BAR_MARKS = ("\r", "it/s", "%|")  # what a tqdm bar writes


def _policy_train(hopper_file: Path, out: Path, *extra: str) -> list[str]:
    return ["policy", "train", "--dataset", str(hopper_file), "--out", str(out), "--preset", "smoke",
            "--final-episodes", "1", "--eval-episodes", "1", "--device", "cpu", *extra]


class _NoCompile:
    """Stands in for Compiled: the losses as they are (the message logic is what is tested, not inductor)."""

    def __init__(self, fn: object) -> None:
        self.fn = fn

    def __call__(self, *args: object) -> object:
        return self.fn(*args)  # type: ignore[operator]


def test_policy_train_off_a_terminal_draws_no_bar_but_says_it_compiles_and_how_long_it_took(
        hopper_file, tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.setattr(prefmoe.rl.iql, "Compiled", _NoCompile)
    assert main(_policy_train(hopper_file, tmp_path / "run", "--steps", "50", "--compile")) == 0
    err = capsys.readouterr().err
    assert not any(mark in err for mark in BAR_MARKS), err
    assert "compiling the update with torch.compile" in err and "update compiled in" in err
    assert "evaluating the final policy over 1 episodes" in err


def test_reward_train_and_relabel_off_a_terminal_draw_no_bar(toy_files, tmp_path, capsys) -> None:
    data, pool = toy_files
    assert main(["reward", "train", "--dataset", str(data), "--labels", str(pool), "--model", "mr", "--out",
                 str(tmp_path / "rm"), "--preset", "smoke", "--device", "cpu"]) == 0
    assert main(["relabel", str(tmp_path / "rm"), "--dataset", str(data), "--out", str(tmp_path / "r.hdf5"),
                 "--device", "cpu"]) == 0
    err = capsys.readouterr().err
    assert not any(mark in err for mark in BAR_MARKS), err


def test_policy_eval_off_a_terminal_says_what_it_evaluates(hopper_file, tmp_path, capsys) -> None:
    assert main(_policy_train(hopper_file, tmp_path / "run", "--steps", "5", "--quiet")) == 0
    capsys.readouterr()
    assert main(["policy", "eval", str(tmp_path / "run"), "--episodes", "1"]) == 0
    err = capsys.readouterr().err
    assert "evaluating the policy mean on hopper-medium-replay over 1 episodes" in err
    assert not any(mark in err for mark in BAR_MARKS), err


def test_ctrl_c_in_policy_train_says_rerunning_resumes_and_from_which_step(hopper_file, tmp_path, capsys,
                                                                           monkeypatch) -> None:
    def interrupted(*args: object, **kwargs: object) -> object:
        train_policies(*args, stop_after=300, **kwargs)  # type: ignore[arg-type]
        raise KeyboardInterrupt

    monkeypatch.setattr(policy_cli, "train_policies", interrupted)
    assert main(_policy_train(hopper_file, tmp_path / "run", "--quiet")) == 130
    err = capsys.readouterr().err
    assert "interrupted; rerun the same command to resume from" in err
    assert f"step 250 of 500 (its latest checkpoint, {tmp_path / 'run' / 'checkpoints' / 'latest'})" in err


def test_ctrl_c_in_reward_train_says_from_which_epoch_it_resumes(toy_files, tmp_path, capsys,
                                                                 monkeypatch) -> None:
    data, pool = toy_files
    real = prefmoe.training.run.train_reward_model
    monkeypatch.setattr(prefmoe.training.run, "train_reward_model",
                        lambda *a, **kw: real(*a, **kw, hooks=(Interrupt(2),)))
    assert main(["reward", "train", "--dataset", str(data), "--labels", str(pool), "--model", "mr", "--out",
                 str(tmp_path / "rm"), "--preset", "smoke", "--device", "cpu", "--quiet"]) == 130
    assert "rerun the same command to resume from epoch 1 of 2 (its last checkpoint" in capsys.readouterr().err
