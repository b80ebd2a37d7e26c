from __future__ import annotations

import json
from pathlib import Path

import pytest

from prefmoe.errors import PrefMoEError
from prefmoe.experiments.pipeline import PipelineConfig
from prefmoe.experiments.run_kind import run_for, run_kind


def _folder(path: Path, config: dict | None = None) -> Path:
    path.mkdir(parents=True)
    if config is not None:
        (path / "config.json").write_text(json.dumps(config))
    return path


REWARD = {"model": "mr", "model_config": {}}
POLICY = {"config": {"steps": 5}, "task": "hopper-medium-replay"}


@pytest.mark.parametrize(("files", "kind"), [
    (lambda p: _folder(p, REWARD), "reward"),
    (lambda p: _folder(p, POLICY), "policy"),
    (lambda p: _folder(p, PipelineConfig().to_dict()), "pipeline"),
    (lambda p: (_folder(p / "seed0", POLICY), _folder(p / "seed1", POLICY)), "seeds"),
    (lambda p: (_folder(p / "results"), (p / "spec.json").write_text("{}")), "sweep"),
    (lambda p: _folder(p), "other"),
    (lambda p: None, "missing"),
])
def test_run_kind_tells_each_folder_from_its_files(tmp_path, files, kind) -> None:
    files(tmp_path / "f")
    assert run_kind(tmp_path / "f").kind == kind


def test_a_pipeline_folder_stands_for_its_reward_and_policy_runs(tmp_path) -> None:
    root = _folder(tmp_path / "run", PipelineConfig().to_dict())
    _folder(root / "reward", REWARD)
    _folder(root / "policy", POLICY)
    assert run_for(root, "reward") == root / "reward" and run_for(root, "policy") == root / "policy"


def test_a_pipeline_folder_of_a_reference_method_has_no_reward_model(tmp_path) -> None:
    root = _folder(tmp_path / "run", PipelineConfig(model="oracle").to_dict())
    with pytest.raises(PrefMoEError, match="reference method 'oracle', which trains no reward model; use "
                                           "`prefmoe policy eval"):
        run_for(root, "reward")


def test_a_pipeline_folder_stopped_after_its_reward_stage_has_no_policy(tmp_path) -> None:
    root = _folder(tmp_path / "run", PipelineConfig(stage="reward").to_dict())
    with pytest.raises(PrefMoEError, match="stopped after its reward stage"):
        run_for(root, "policy")


def test_an_unfinished_pipeline_folder_says_to_rerun_it(tmp_path) -> None:
    root = _folder(tmp_path / "run", PipelineConfig().to_dict())
    with pytest.raises(PrefMoEError, match="has not reached its policy stage yet.*rerun the same `prefmoe run`"):
        run_for(root, "policy")
