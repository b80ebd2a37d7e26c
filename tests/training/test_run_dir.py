"""Resuming checks the run's identity; a config field added after the run started counts as its default."""

from __future__ import annotations

import pytest

from prefmoe.errors import PrefMoEError
from prefmoe.models.config import model_preset
from prefmoe.training.config import train_preset
from prefmoe.training.run_dir import RunDir


def _config(**train_changes: object) -> dict:
    train = {**train_preset("smoke").to_dict(), **train_changes}
    return {"model": "mr", "model_config": model_preset("smoke").to_dict(), "train_config": train,
            "dataset_fingerprint": "d", "pool_fingerprint": "p", "seed": 0}


def test_a_field_missing_from_an_older_config_counts_as_its_default(tmp_path):
    old = _config()
    del old["train_config"]["precision"]
    run = RunDir(tmp_path / "run")
    run.write_config(old)
    run.check_same_run(_config())  # precision "fp32" is the default the old run used


def test_a_field_missing_from_an_older_config_with_a_non_default_value_is_refused(tmp_path):
    old = _config()
    del old["train_config"]["precision"]
    run = RunDir(tmp_path / "run")
    run.write_config(old)
    with pytest.raises(PrefMoEError, match="train_config.precision"):
        run.check_same_run(_config(precision="bf16"))


def test_a_changed_field_is_refused(tmp_path):
    run = RunDir(tmp_path / "run")
    run.write_config(_config())
    with pytest.raises(PrefMoEError, match="train_config.epochs 2 -> 3"):
        run.check_same_run(_config(epochs=3))
