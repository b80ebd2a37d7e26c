from __future__ import annotations

import json

import numpy as np
import pytest

from prefmoe.cli.main import main
from prefmoe.data.hdf5 import save_hdf5
from tests.cli.conftest import write_toy_files
from tests.conftest import make_dataset


@pytest.fixture
def files(tmp_path):
    return write_toy_files(tmp_path, n_episodes=8, length=40, n_pairs=120, seg=10)


def _train_args(data, pool, out, *extra):
    return ["reward", "train", "--dataset", str(data), "--labels", str(pool), "--out", str(out), "--preset", "smoke",
            "--device", "cpu", "--quiet", *extra]


def test_reward_train_then_eval_json_reports_accuracy_and_routing(files, tmp_path, capsys) -> None:
    data, pool = files
    run = tmp_path / "run"
    assert main(_train_args(data, pool, run, "--model", "prefmoe", "--experts", "2", "--epochs", "2")) == 0
    assert "finished after 2 epochs" in capsys.readouterr().out
    config = json.loads((run / "config.json").read_text())
    assert config["model_config"]["experts"] == 2 and config["train_config"]["epochs"] == 2
    assert main(["reward", "eval", str(run), "--labels", str(pool), "--json", "--shuffles", "10"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["split"] == "validation" and m["model"] == "prefmoe"
    assert {"val_accuracy", "gt_accuracy", "return_spearman", "bayes_ceiling"} <= set(m)
    assert len(m["routing"]["utilization"]) == 2
    assert {"entropy", "mutual_information", "ami_type", "ami_annotator", "ami_corrupted"} <= set(m["routing"])
    assert main(["reward", "eval", str(run), "--labels", str(pool), "--shuffles", "10"]) == 0
    assert "AMI(expert, type)" in capsys.readouterr().out


def test_rerunning_reward_train_on_a_finished_run_reports_it_finished(files, tmp_path, capsys) -> None:
    data, pool = files
    args = _train_args(data, pool, tmp_path / "run", "--model", "mr", "--balance-coef", "0")
    assert main(args) == 0
    capsys.readouterr()
    assert main(args) == 0
    assert "already finished" in capsys.readouterr().out


@pytest.mark.parametrize(("extra", "message"), [
    (["--model", "nosuch"], "unknown reward model 'nosuch'"),
    (["--model", "mr", "--epochs", "0"], "--epochs must be at least 1"),
    (["--model", "mr", "--device", "tpu"], "unknown device 'tpu'"),
    (["--model", "mr", "--threads", "0"], "--threads must be at least 1"),
    (["--model", "mr", "--preset", "smoke", "--lr", "-1"], "invalid lr"),
])
def test_reward_train_bad_arguments_exit_2_with_one_line(files, tmp_path, capsys, extra, message) -> None:
    data, pool = files
    assert main(_train_args(data, pool, tmp_path / "run", *extra)) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "run" / "checkpoints").exists()


def test_reward_train_with_a_missing_pool_exits_2_and_writes_nothing(files, tmp_path, capsys) -> None:
    data, _ = files
    assert main(_train_args(data, tmp_path / "none.pool", tmp_path / "run", "--model", "mr")) == 2
    assert "none.pool" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_reward_train_with_a_pool_of_another_dataset_exits_2(files, tmp_path, capsys) -> None:
    _, pool = files
    other = save_hdf5(make_dataset(n_episodes=8, length=40, seed=5), tmp_path / "other.hdf5")
    assert main(_train_args(other, pool, tmp_path / "run", "--model", "mr")) == 2
    assert "was built for dataset" in capsys.readouterr().err


def test_reward_eval_of_a_folder_that_is_no_run_exits_2(files, tmp_path, capsys) -> None:
    _, pool = files
    assert main(["reward", "eval", str(tmp_path), "--labels", str(pool)]) == 2
    assert "config.json" in capsys.readouterr().err


def test_reward_eval_on_a_different_dataset_exits_2(files, tmp_path, capsys) -> None:
    data, pool = files
    assert main(_train_args(data, pool, tmp_path / "run", "--model", "mr")) == 0
    other = save_hdf5(make_dataset(n_episodes=8, length=40, seed=5), tmp_path / "other.hdf5")
    capsys.readouterr()
    assert main(["reward", "eval", str(tmp_path / "run"), "--labels", str(pool), "--dataset", str(other)]) == 2
    assert "not the dataset" in capsys.readouterr().err


def test_rime_uncertainty_choice_is_recorded_and_a_resume_with_another_is_refused(files, tmp_path, capsys) -> None:
    data, pool = files
    run = tmp_path / "rime"
    assert main(_train_args(data, pool, run, "--model", "rime", "--epochs", "2", "--rime-uncertainty", "std")) == 0
    config = json.loads((run / "config.json").read_text())
    assert config["label_filter_config"]["uncertainty"] == "std"
    capsys.readouterr()
    assert main(_train_args(data, pool, run, "--model", "rime", "--epochs", "2")) == 2
    assert "label_filter_config" in capsys.readouterr().err


def test_rime_flags_for_a_model_without_the_label_filter_exit_2_before_anything_is_written(files, tmp_path,
                                                                                          capsys) -> None:
    data, pool = files
    run = tmp_path / "mr"
    assert main(_train_args(data, pool, run, "--model", "mr", "--epochs", "1", "--rime-alpha", "0.3")) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "rime_alpha" in err and "mr has none" in err
    assert not run.exists()


def test_the_eval_text_names_the_ceiling_an_expectation_on_the_evaluated_labels_with_its_range() -> None:
    from prefmoe.cli.reward import ceiling_text

    text = ceiling_text({"bayes_ceiling": 0.87, "bayes_ceiling_ci95": [0.73, 1.0], "bayes_ceiling_n": 23})
    assert text == ("Bayes ceiling 0.870 (expected on these 23 labels; 95% range 0.730-1.000, so a small split can "
                    "exceed the expectation by chance)")


def test_annotator_model_eval_json_reports_memberships_and_each_relabeling_reward(files, tmp_path, capsys) -> None:
    data, pool = files
    run = tmp_path / "ann"
    assert main(_train_args(data, pool, run, "--model", "prefmoe-annotator", "--experts", "2", "--epochs", "2",
                            "--membership-entropy", "0.1")) == 0
    config = json.loads((run / "config.json").read_text())
    assert config["model_config"]["annotators"] == 4 and config["model_config"]["membership_entropy"] == 0.1
    capsys.readouterr()
    assert main(["reward", "eval", str(run), "--labels", str(pool), "--json", "--shuffles", "10"]) == 0
    m = json.loads(capsys.readouterr().out)
    a = m["annotators"]
    assert m["routing"] is None and a["n_annotators"] == 4 and len(a["population"]) == 2
    assert {"ami_type", "ami_type_null", "confident_share", "membership_entropy", "population_accuracy"} <= set(a)
    assert set(a["rewards"]) == {"population", "majority", "expert-0", "expert-1"}
    assert a["rewards"]["population"]["gt_accuracy"] == m["gt_accuracy"]
    largest = f"expert-{int(np.argmax(a['population']))}"
    assert a["rewards"]["majority"] == a["rewards"][largest]
    assert main(["reward", "eval", str(run), "--labels", str(pool), "--shuffles", "10"]) == 0
    assert "AMI(argmax membership, type)" in capsys.readouterr().out
