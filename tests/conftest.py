"""Shared fixtures: small datasets the tests write themselves (the shared benchmark data is optional)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from prefmoe.data.dataset import OfflineDataset

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def load_benchmark(name: str) -> ModuleType:
    """The script benchmarks/`name`.py, loaded from its path (benchmarks/ is no package) and registered in
    sys.modules before it runs, as dataclasses defined in it need."""
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def make_dataset(n_episodes: int = 6, length: int = 40, obs_dim: int = 5, act_dim: int = 2, seed: int = 0,
                 terminate_every: int = 3) -> OfflineDataset:
    """Random transitions in episodes of `length` steps; every `terminate_every`-th episode terminates."""
    rng = np.random.default_rng(seed)
    n = n_episodes * length
    obs = rng.normal(size=(n + 1, obs_dim)).astype(np.float32)
    terminals = np.zeros(n, bool)
    timeouts = np.zeros(n, bool)
    for e in range(n_episodes):
        end = (e + 1) * length - 1
        if e % terminate_every == terminate_every - 1:
            terminals[end] = True
        else:
            timeouts[end] = True
    actions = rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32)
    rewards = rng.normal(size=n).astype(np.float32)
    next_obs = obs[1:].copy()
    # a terminated episode's last next observation is not the next episode's first one (that is a reset)
    next_obs[terminals] = rng.normal(size=(int(terminals.sum()), obs_dim)).astype(np.float32)
    return OfflineDataset(
        observations=obs[:-1], actions=actions, rewards=rewards, next_observations=next_obs, terminals=terminals,
        timeouts=timeouts, metadata={"env_id": "Toy-v0"}, source="toy",
    )


@pytest.fixture
def toy_dataset() -> OfflineDataset:
    return make_dataset()


@pytest.fixture(scope="module")
def button_press(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny button-press dataset (4 episodes), built once per test module: the pipeline, sweep and CLI tests'."""
    from prefmoe.data.build_metaworld import build_metaworld, default_config

    path = tmp_path_factory.mktemp("data") / "button-press.hdf5"
    build_metaworld("button-press", path, default_config("button-press", episodes=4), seed=0, progress=False)
    return path


# Tests that read ../shared/data carry this marker; without the data they are reported as skipped, never passed.
requires_shared_data = pytest.mark.skipif(
    not (SHARED_DATA / "hopper-medium-replay.hdf5").exists(), reason="../shared/data is not present"
)


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PREFMOE_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("PREFMOE_DATA", raising=False)
