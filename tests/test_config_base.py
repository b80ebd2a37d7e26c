"""The one config mechanism: checked on construction, presets by one lookup, None keeps the preset's value."""

from __future__ import annotations

import subprocess
import sys

import pytest

from prefmoe.data.build_antmaze import PRESETS as ANTMAZE_PRESETS
from prefmoe.data.build_antmaze import AntMazeBuildConfig
from prefmoe.data.build_locomotion import LocomotionBuildConfig
from prefmoe.data.build_metaworld import MetaWorldBuildConfig
from prefmoe.data.sac_snapshots import SACTrainConfig
from prefmoe.errors import InvalidField, PrefMoEError
from prefmoe.experiments.pipeline import PipelineConfig
from prefmoe.models.config import MODEL_PRESETS, ModelConfig
from prefmoe.prefs.crowd import CrowdConfig
from prefmoe.rl.config import PRESETS as IQL_PRESETS
from prefmoe.rl.config import IQLConfig
from prefmoe.training.config import TrainConfig
from prefmoe.training.rime import RimeConfig


@pytest.mark.parametrize(("config", "values", "message"), [
    (IQLConfig, {"steps": 0}, "invalid steps = 0"),
    (IQLConfig, {"expectile": 1.5}, "invalid expectile"),
    (IQLConfig, {"algo": "sac"}, "unknown algo 'sac'"),
    (CrowdConfig, {"mistake": 2.0}, "invalid mistake"),
    (CrowdConfig, {"assignment": "by-colour"}, "unknown assignment 'by-colour'"),
    (PipelineConfig, {"pairs": 0}, "invalid pairs"),
    (PipelineConfig, {"model": "nope"}, "unknown model 'nope'"),
    (PipelineConfig, {"task": "hoper-medium-replay"}, "unknown task"),
    (ModelConfig, {"width": 0}, "invalid width"),
    (TrainConfig, {"precision": "fp8"}, "unknown precision 'fp8'"),
    (RimeConfig, {"rho_rate": 0.0}, "invalid rho_rate"),
    (MetaWorldBuildConfig, {"random_fraction": 2.0}, "invalid random_fraction"),
    (SACTrainConfig, {"net_arch": (64, 0)}, "invalid net_arch"),
    (LocomotionBuildConfig, {"rollout_steps": 0}, "invalid rollout_steps"),
    (AntMazeBuildConfig, {"transitions": 1500}, "a multiple of episode_steps"),
    (IQLConfig, {"lr": float("inf")}, "invalid lr = inf .lr must be a finite number"),
    (TrainConfig, {"lr": float("nan")}, "invalid lr = nan"),
    (CrowdConfig, {"mistake": float("nan")}, "invalid mistake = nan"),
])
def test_every_config_refuses_an_invalid_value_when_it_is_made(config, values, message) -> None:
    with pytest.raises(PrefMoEError, match=message):
        config(**values)


@pytest.mark.parametrize(("values", "message"), [
    ({"task": 5}, "invalid task = 5 .task must be a string"),
    ({"pairs": "200"}, "invalid pairs = '200' .pairs must be an integer"),
    ({"pairs": True}, "invalid pairs = True .pairs must be an integer"),
    ({"annotators": 2.0}, "invalid annotators = 2.0 .annotators must be an integer or null"),
    ({"flip_rate": [0.1]}, "invalid flip_rate = .0.1. .flip_rate must be a number"),
])
def test_a_mapping_with_a_value_of_another_type_than_its_field_is_refused(values, message) -> None:
    with pytest.raises(InvalidField, match=message):
        PipelineConfig.from_dict(values)


def test_a_mapping_keeps_an_integer_in_a_float_field_as_written() -> None:
    assert type(PipelineConfig.from_dict({"flip_rate": 0}).flip_rate) is int


def test_an_invalid_field_error_carries_the_field_and_its_rule() -> None:
    with pytest.raises(InvalidField) as exc:
        IQLConfig(log_every=0)
    assert (exc.value.config, exc.value.field, exc.value.value) == ("IQLConfig", "log_every", 0)
    assert exc.value.with_flag("--log-every") == "IQLConfig: invalid log_every = 0 (--log-every must be positive)"


def test_fields_left_for_the_task_to_fill_may_be_none() -> None:
    paper = IQLConfig.from_preset(IQL_PRESETS, "paper")
    assert (paper.expectile, paper.eval_every, paper.final_eval_episodes) == (None, None, None)
    assert PipelineConfig().annotators is None and RimeConfig().warmup_span is None


def test_a_preset_is_looked_up_once_with_the_closest_name_and_none_keeps_its_value() -> None:
    with pytest.raises(PrefMoEError, match="unknown model preset 'smok'; did you mean 'smoke'"):
        ModelConfig.from_preset(MODEL_PRESETS, "smok", "model preset")
    smoke = IQLConfig.from_preset(IQL_PRESETS, "smoke", steps=None, lr=1e-3)
    assert (smoke.steps, smoke.lr) == (500, 1e-3)
    with pytest.raises(PrefMoEError, match="unknown field"):
        IQLConfig.from_preset(IQL_PRESETS, "smoke", stepz=3)


def test_a_nested_config_round_trips_through_its_dict_and_json() -> None:
    import json

    config = ANTMAZE_PRESETS["smoke"]
    assert AntMazeBuildConfig.from_dict(config.to_dict()) == config
    assert AntMazeBuildConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config  # lists -> tuples
    assert config.replace(transitions=20_000).train == config.train


def test_commands_that_do_not_build_datasets_do_not_import_the_builders() -> None:
    code = ("import sys; from prefmoe.cli.main import build_parser; build_parser('data').parse_args(['data', 'list']);"
            "print(any(m.startswith('prefmoe.data.build_') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
