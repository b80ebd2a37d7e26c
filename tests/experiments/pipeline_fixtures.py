"""Helpers of the pipeline, sweep and cost tests (their dataset fixture, `button_press`, is in tests/conftest.py):
a spec of a few smoke-budget cells on a dataset, and a data locator that finds nothing but its own cache."""

from __future__ import annotations

from pathlib import Path

from prefmoe.data.locate import DataLocator
from prefmoe.experiments.spec import Spec, parse_spec


def tiny_spec(dataset: Path, grids: list[dict] | None = None, seeds: list[int] | None = None) -> Spec:
    defaults = {"task": "button-press", "dataset": str(dataset), "preset": "smoke", "pairs": 40, "annotators": 4,
                "reward_epochs": 1, "policy_steps": 20, "threads": 1, "device": "cpu"}
    return parse_spec({"name": "tiny", "defaults": defaults, "grids": grids or [{"model": ["mr", "prefmoe"]}],
                       "seeds": seeds or [0]})


def local_locator(tmp_path: Path) -> DataLocator:
    return DataLocator(search_path=(), cache_dir=tmp_path / "cache")


def quiet(_msg: str) -> None:
    pass
