"""Fixtures of the pipeline, sweep and cost tests: a tiny button-press dataset, built once per test module."""

from __future__ import annotations

from pathlib import Path

import pytest

from prefmoe.data.build_metaworld import build_metaworld, default_config


@pytest.fixture(scope="module")
def button_press(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("data") / "button-press.hdf5"
    build_metaworld("button-press", path, default_config("button-press", episodes=4), seed=0, progress=False)
    return path
