"""`prefmoe run`: settings from --config and the flags, what it shows while it runs, and its summary."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from prefmoe.cli.main import build_parser, main
from prefmoe.cli.run import format_summary, pipeline_settings
from prefmoe.errors import PrefMoEError
from prefmoe.experiments.pipeline import PipelineConfig


def _settings(*argv: str) -> dict:
    return pipeline_settings(build_parser("run").parse_args(["run", *argv]))


def test_a_json_config_sets_the_run_and_flags_given_override_it(tmp_path) -> None:
    (tmp_path / "run.json").write_text(json.dumps({"model": "mr", "seed": 3, "flip_rate": 0, "preset": "smoke"}))
    values = _settings("--config", str(tmp_path / "run.json"), "--seed", "5")
    assert values == {"model": "mr", "seed": 5, "flip_rate": 0.0, "preset": "smoke"}
    assert PipelineConfig(**values).model == "mr"


def test_flags_not_given_leave_the_config_files_values(tmp_path) -> None:
    (tmp_path / "run.json").write_text(json.dumps({"task": "hopper-medium-replay", "pairs": 100}))
    assert _settings("--config", str(tmp_path / "run.json")) == {"task": "hopper-medium-replay", "pairs": 100}


def test_a_yaml_config_is_read_when_pyyaml_is_installed(tmp_path) -> None:
    pytest.importorskip("yaml")
    (tmp_path / "run.yaml").write_text("model: prefmoe\nexperts: 2\nannotators: null\n")
    assert _settings("button-press", "--config", str(tmp_path / "run.yaml")) == {
        "task": "button-press", "model": "prefmoe", "experts": 2, "annotators": None}


def test_a_yaml_config_without_pyyaml_is_a_one_line_error(tmp_path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "yaml", None)  # import yaml now raises ImportError
    (tmp_path / "run.yaml").write_text("model: mr\n")
    with pytest.raises(PrefMoEError, match="run.yaml: a YAML config needs the pyyaml package"):
        _settings("--config", str(tmp_path / "run.yaml"))


@pytest.mark.parametrize(("content", "message"), [
    ({"modle": "mr"}, "run.json: unknown key 'modle'; did you mean 'model'?"),
    ({"seed": "one"}, "run.json: seed must be int, got 'one'"),
    ({"pairs": None}, "run.json: pairs must be int, got None"),
    ({"flip_rate": True}, "run.json: flip_rate must be float, got True"),
    (["model", "mr"], "run.json: expected a mapping of settings, got list"),
])
def test_a_bad_config_file_is_one_line_naming_the_file(tmp_path, capsys, content, message) -> None:
    (tmp_path / "run.json").write_text(json.dumps(content))
    assert main(["run", "--config", str(tmp_path / "run.json"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("name", "text", "message"), [
    ("run.json", '{"flip_rate": 1' + "0" * 400 + "}",
     "run.json: flip_rate must be a finite number, got an integer too large for a float"),
    ("run.json", "[" * 100_000 + "]" * 100_000, "run.json: not valid JSON (nested too deeply)"),
    ("run.yaml", "dataset: 2020-13-45\n", "run.yaml: not valid YAML (month must be in 1..12)"),
    ("run.yaml", "flip_rate: !!float abc\n", "run.yaml: not valid YAML (could not convert string to float"),
    ("run.yaml", "pairs: " + "1" * 5000 + "\n", "run.yaml: not valid YAML (Exceeds the limit (4300 digits)"),
    ("run.yaml", "[" * 5000 + "]" * 5000, "run.yaml: not valid YAML (maximum recursion depth exceeded"),
])
def test_a_config_file_of_impossible_values_or_deep_nesting_is_one_line_naming_the_file(tmp_path, capsys, name, text,
                                                                                       message) -> None:
    if name.endswith(".yaml"):
        pytest.importorskip("yaml")
    (tmp_path / name).write_text(text)
    assert main(["run", "--config", str(tmp_path / name), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err
    assert not (tmp_path / "out").exists()


def test_run_off_a_terminal_draws_no_bar_and_logs_its_stages(button_press, tmp_path, capsys) -> None:  # noqa: F811
    assert main(["run", "--dataset", str(button_press), "--preset", "smoke", "--pairs", "60", "--annotators", "4",
                 "--reward-epochs", "1", "--policy-steps", "20", "--threads", "1", "--device", "cpu", "--out",
                 str(tmp_path / "run")]) == 0
    captured = capsys.readouterr()
    assert not any(mark in captured.err for mark in ("\r", "it/s", "%|")), captured.err
    assert "[policy] done" in captured.out and "evaluating the final policy" in captured.out


def test_the_summary_names_the_pools_and_the_validation_splits_ceilings() -> None:
    result = {"config": {"task": "button-press", "model": "mr", "preset": "cpu", "seed": 0},
              "dataset": {"n_transitions": 10, "n_episodes": 1, "success_rate": 0.4},
              "pool": {"n_pairs": 2000, "n_annotators": 10, "tie_rate": 0.1, "gt_agreement": 0.8,
                       "bayes_ceiling": 0.87, "bayes_ceiling_n": 1800},
              "reward": {"val_accuracy": 0.91, "bayes_ceiling": 0.86, "bayes_ceiling_ci95": [0.72, 1.0],
                         "bayes_ceiling_n": 23, "gt_accuracy": 0.8, "return_spearman": 0.5}}
    text = format_summary(result, "out")
    assert "pool Bayes ceiling 87.0% (expected over its 1800 non-tie labels)" in text
    assert "validation accuracy 91.0% (Bayes ceiling of the same 23 validation labels 86.0%, 95% range " \
           "72.0%-100.0%)" in text


def test_run_help_shows_each_settings_default(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "(default 2000)" in out and "--config FILE" in out


def test_a_summary_of_a_run_made_before_the_ceiling_range_still_prints(tmp_path: Path) -> None:
    result = {"config": {"task": "t", "model": "mr", "preset": "cpu", "seed": 0},
              "dataset": {"n_transitions": 10, "n_episodes": 1},
              "pool": {"n_pairs": 5, "n_annotators": 1, "tie_rate": 0, "gt_agreement": 1, "bayes_ceiling": 0.9},
              "reward": {"val_accuracy": 0.9, "bayes_ceiling": 0.9}}
    assert "(expected over the whole pool)" in format_summary(result, "out")


def test_the_summary_names_the_behaviour_datas_and_the_policys_metric_as_the_score_it_reads() -> None:
    base = {"config": {"task": "t", "model": "mr", "preset": "cpu", "seed": 0}}
    metaworld = format_summary({**base, "dataset": {"n_transitions": 10, "n_episodes": 1, "success_rate": 0.4},
                                "eval": {"metric": "success_rate", "score": 90.0, "ci95": [80.0, 95.0],
                                         "episodes": 50}}, "out")
    assert "behaviour success rate 40.0%" in metaworld and "policy    success rate 90.0" in metaworld
    assert "lies above the behaviour data's 40.0" in metaworld
    gym = format_summary({**base, "dataset": {"n_transitions": 10, "n_episodes": 1, "normalized_score_mean": 55.0},
                          "eval": {"metric": "normalized_score", "score": 50.0, "ci95": [45.0, 57.0],
                                   "episodes": 10}}, "out")
    assert "behaviour normalized score 55.0\n" in gym and "policy    normalized score 50.0" in gym
    assert "includes the behaviour data's 55.0" in gym
    unknown = format_summary({**base, "dataset": {"n_transitions": 10, "n_episodes": 1}}, "out")
    assert "behaviour normalized score -" in unknown
