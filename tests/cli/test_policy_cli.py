from __future__ import annotations

import json
from pathlib import Path

import pytest

from prefmoe.cli.main import main


def _one_line_error(capsys: pytest.CaptureFixture[str], code: int, needle: str) -> None:
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("prefmoe: error:") and err.count("\n") == 1 and needle in err
    assert "Traceback" not in err


def test_train_then_eval_json_agree(hopper_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    code = main(["policy", "train", "--dataset", str(hopper_file), "--out", str(run), "--preset", "smoke",
                 "--steps", "20", "--final-episodes", "1", "--quiet", "--json"])
    assert code == 0
    trained = json.loads(capsys.readouterr().out)
    assert trained["task"] == "hopper-medium-replay" and trained["episodes"] == 1
    assert main(["policy", "eval", str(run), "--json"]) == 0
    evaluated = json.loads(capsys.readouterr().out)
    assert evaluated["metric"] == "normalized_score"
    assert evaluated["score"] == trained["score"] and evaluated["returns"] == trained["returns"]
    assert set(evaluated) >= {"score", "best", "episodes", "ci95", "returns", "return_mean"}
    assert main(["policy", "train", "--dataset", str(hopper_file), "--out", str(run), "--preset", "smoke",
                 "--steps", "20", "--final-episodes", "1", "--quiet"]) == 0
    assert "already finished" in capsys.readouterr().out


def test_dataset_given_as_a_task_name_is_found_on_the_data_path(hopper_file: Path, tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "data"
    folder.mkdir()
    (folder / "hopper-medium-replay.hdf5").write_bytes(hopper_file.read_bytes())
    monkeypatch.setenv("PREFMOE_DATA", str(folder))
    code = main(["policy", "train", "--dataset", "hopper-medium-replay", "--out", str(tmp_path / "r"), "--algo", "bc",
                 "--preset", "smoke", "--steps", "5", "--final-episodes", "1", "--quiet", "--json"])
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result["algo"] == "bc" and result["dataset"].endswith("data/hopper-medium-replay.hdf5")


def test_missing_dataset_exits_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["policy", "train", "--dataset", str(tmp_path / "nope.hdf5"), "--out", str(tmp_path / "r")])
    _one_line_error(capsys, code, "nope.hdf5: no such file")
    assert not (tmp_path / "r").exists()


def test_unknown_task_exits_2(hopper_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["policy", "train", "--dataset", str(hopper_file), "--out", str(tmp_path / "r"), "--task", "hoper"])
    _one_line_error(capsys, code, "unknown task 'hoper'")


def test_eval_of_a_non_run_dir_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _one_line_error(capsys, main(["policy", "eval", str(tmp_path)]), "not a policy run")


def test_bad_step_count_exits_2_before_writing(hopper_file: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["policy", "train", "--dataset", str(hopper_file), "--out", str(tmp_path / "r"), "--steps", "0"])
    _one_line_error(capsys, code, "steps must be positive")
    assert not (tmp_path / "r").exists()


def test_seeds_write_one_evaluable_run_dir_per_seed(hopper_file: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cell"
    argv = ["policy", "train", "--dataset", str(hopper_file), "--out", str(out), "--preset", "smoke", "--steps", "20",
            "--final-episodes", "1", "--quiet", "--seeds", "0", "2", "--json"]
    assert main(argv) == 0
    trained = json.loads(capsys.readouterr().out)
    assert list(trained) == [str(out / "seed0"), str(out / "seed2")]
    assert sorted(p.name for p in out.iterdir()) == ["seed0", "seed2"]
    assert main(["policy", "eval", str(out / "seed2"), "--json"]) == 0
    evaluated = json.loads(capsys.readouterr().out)
    assert evaluated["returns"] == trained[str(out / "seed2")]["returns"]
    assert json.loads((out / "seed2" / "config.json").read_text())["config"]["seed"] == 2
    assert main(argv[:-1]) == 0
    assert capsys.readouterr().out.count("already finished") == 2


def test_seed_and_seeds_are_exclusive(hopper_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["policy", "train", "--dataset", str(hopper_file), "--out", str(tmp_path), "--seed", "1", "--seeds", "2"])
    assert "not allowed with argument" in capsys.readouterr().err
