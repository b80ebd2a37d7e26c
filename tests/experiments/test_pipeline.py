"""The pipeline as one command: every stage runs, its outputs stay in the run folder and a rerun reuses them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from prefmoe.cli.main import main
from prefmoe.data.build_metaworld import build_metaworld, default_config
from prefmoe.data.locate import DataLocator, load_dataset
from prefmoe.errors import PrefMoEError
from prefmoe.experiments.pipeline import PipelineConfig, run_pipeline


@pytest.fixture(scope="module")
def button_press(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("data") / "button-press.hdf5"
    build_metaworld("button-press", path, default_config("button-press", episodes=4), seed=0, progress=False)
    return path


def _config(dataset: Path, **changes: object) -> PipelineConfig:
    values = dict(preset="smoke", dataset=str(dataset), pairs=60, annotators=4, reward_epochs=1, policy_steps=20,
                  threads=1, device="cpu")
    values.update(changes)
    return PipelineConfig(**values)


def _locator(tmp_path: Path) -> DataLocator:
    return DataLocator(search_path=(), cache_dir=tmp_path / "cache")


def test_pipeline_runs_every_stage_and_writes_a_result_with_eval_reward_metrics_and_config(button_press, tmp_path):
    result = run_pipeline(_config(button_press), tmp_path / "run", _locator(tmp_path), log=lambda _m: None,
                          progress=False)
    on_disk = json.loads((tmp_path / "run" / "result.json").read_text())
    assert on_disk["eval"]["metric"] == "success_rate"
    assert 0.0 <= on_disk["eval"]["score"] <= 100.0
    assert on_disk["reward"]["val_accuracy"] is not None
    assert on_disk["config"]["model"] == "prefmoe" and on_disk["config"]["threads"] == 1
    assert set(result["stages"]) == {"pool", "reward", "relabel", "policy"}
    for name in ("pool.safetensors", "reward/config.json", "relabeled.hdf5", "policy/result.json"):
        assert (tmp_path / "run" / name).exists(), name


def test_rerunning_a_finished_run_reuses_every_stage_and_gives_the_same_result(button_press, tmp_path):
    messages: list[str] = []
    first = run_pipeline(_config(button_press), tmp_path / "run", _locator(tmp_path), log=lambda _m: None,
                         progress=False)
    second = run_pipeline(_config(button_press), tmp_path / "run", _locator(tmp_path), log=messages.append,
                          progress=False)
    assert [m for m in messages if "running" in m] == []
    assert second["eval"] == first["eval"] and second["reward"] == first["reward"]


def test_seeds_vary_the_reward_model_but_not_the_pool(button_press, tmp_path):
    run_pipeline(_config(button_press, seed=0, stage="reward"), tmp_path / "a", _locator(tmp_path),
                 log=lambda _m: None, progress=False)
    run_pipeline(_config(button_press, seed=1, stage="reward"), tmp_path / "b", _locator(tmp_path),
                 log=lambda _m: None, progress=False)
    assert (tmp_path / "a" / "pool.safetensors").read_bytes() == (tmp_path / "b" / "pool.safetensors").read_bytes()
    assert not (tmp_path / "a" / "relabeled.hdf5").exists()


def test_oracle_zero_and_bc_skip_the_reward_stages(button_press, tmp_path):
    for model in ("oracle", "zero", "bc"):
        result = run_pipeline(_config(button_press, model=model), tmp_path / model, _locator(tmp_path),
                              log=lambda _m: None, progress=False)
        assert set(result["stages"]) == {"policy"}
        assert result["eval"]["algo"] == ("bc" if model == "bc" else "iql")
    policy = json.loads((tmp_path / "zero" / "policy" / "config.json").read_text())
    assert policy["reward_scaling"]["scale"] == 1.0  # IQL saw the constant reward, not the task's
    oracle = json.loads((tmp_path / "oracle" / "policy" / "config.json").read_text())
    assert oracle["reward_scaling"]["scale"] != 1.0


def test_a_run_folder_with_other_settings_is_refused(button_press, tmp_path):
    run_pipeline(_config(button_press, stage="reward"), tmp_path / "run", _locator(tmp_path), log=lambda _m: None,
                 progress=False)
    with pytest.raises(PrefMoEError, match="other settings"):
        run_pipeline(_config(button_press, stage="reward", pairs=50), tmp_path / "run", _locator(tmp_path),
                     log=lambda _m: None, progress=False)


def test_cli_run_with_an_unknown_model_exits_2_with_one_line(capsys):
    assert main(["run", "button-press", "--model", "nope", "--out", "unused"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown model 'nope'" in err[0]


def test_every_run_flag_has_its_own_help_from_the_field_docstring():
    import dataclasses

    from prefmoe.cli.run import _doc

    helps = {f.name: _doc(f.name) for f in dataclasses.fields(PipelineConfig) if f.name != "task"}
    assert all(helps.values()), [name for name, text in helps.items() if not text]
    assert len(set(helps.values())) == len(helps)
    assert "cuda" in helps["device"] and "threads" in helps["threads"]


def test_the_run_summary_says_where_the_policy_lies_against_the_behaviour_data():
    from prefmoe.cli.run import format_summary

    def summary(lo: float, hi: float) -> str:
        result = {"config": {"task": "button-press", "model": "mr", "preset": "cpu", "seed": 0},
                  "dataset": {"n_transitions": 10, "n_episodes": 1, "success_rate": 0.43},
                  "eval": {"metric": "success_rate", "score": (lo + hi) / 2, "ci95": [lo, hi], "episodes": 50}}
        return format_summary(result, "out")

    assert "its 95% CI lies below the behaviour data's 43.0" in summary(5.6, 23.8)
    assert "its 95% CI lies above the behaviour data's 43.0" in summary(54.2, 79.2)
    assert "its 95% CI includes the behaviour data's 43.0" in summary(30.0, 50.0)


def test_the_run_summary_of_an_annotator_aware_model_shows_its_memberships():
    from prefmoe.cli.run import format_summary

    result = {"config": {"task": "hopper-medium-replay", "model": "prefmoe-annotator", "preset": "cpu", "seed": 0},
              "dataset": {"n_transitions": 10, "n_episodes": 1, "normalized_score_mean": 13.0},
              "reward": {"val_accuracy": 0.83, "bayes_ceiling": 0.94, "gt_accuracy": 0.95, "return_spearman": 0.97,
                         "routing": None, "annotators": {"ami_type": 0.374, "confident_share": 0.1,
                                                         "expert_annotators": [3, 1, 5, 1],
                                                         "population_accuracy": 0.638}}}
    text = format_summary(result, "out")
    assert "AMI(argmax membership, annotator type) 0.374" in text and "population mixture 63.8%" in text


def test_a_later_field_at_its_default_leaves_cell_ids_of_earlier_runs_unchanged():
    from prefmoe.experiments.spec import cell_id

    earlier = {"annotators": None, "assignment": "random", "balance_coef": None, "crowd": "mixed", "dataset": None,
               "device": "cpu", "experts": None, "flip_rate": 0.0, "labels": None, "model": "oracle", "pairs": 2000,
               "policy_steps": None, "pool_seed": 0, "preset": "cpu", "reward_epochs": None, "seed": 0,
               "segment_len": None, "stage": "all", "subsample": None, "task": "button-press", "threads": 1}
    config = PipelineConfig.from_dict(earlier)  # written by 0.1.0 before relabel_stride existed
    assert config.relabel_stride == 1 and config.to_dict() == earlier
    assert cell_id(config) == "button-press--oracle--s0--72d0406a4b"  # the id 0.1.0 gave this cell
    strided = config.replace(relabel_stride=20)
    assert strided.to_dict()["relabel_stride"] == 20 and cell_id(strided) != cell_id(config)
    with pytest.raises(PrefMoEError, match="relabel_stride"):
        PipelineConfig(relabel_stride=0).validate()


def test_the_pipeline_relabels_with_the_configured_stride(button_press, tmp_path):
    result = run_pipeline(_config(button_press, model="pt", relabel_stride=20), tmp_path / "run",
                          _locator(tmp_path), log=lambda _m: None, progress=False)
    meta = load_dataset(tmp_path / "run" / "relabeled.hdf5").metadata["relabel"]
    assert meta["stride"] == 20 and meta["exact"] is False and result["config"]["relabel_stride"] == 20
