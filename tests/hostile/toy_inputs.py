"""The small valid inputs that the hostile-input tests and the reader fuzzer (benchmarks/fuzz_readers.py) start from."""

from __future__ import annotations

from pathlib import Path

from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.hdf5 import load_hdf5, save_hdf5
from prefmoe.prefs.pool import PreferencePool, dataset_metadata
from tests.conftest import make_dataset
from tests.training.planted import action_sum_pool


def toy_dataset_and_pool(folder: Path) -> tuple[Path, OfflineDataset, PreferencePool]:
    """The toy dataset (6 episodes of 30 steps) saved as `folder/toy.hdf5`, that file loaded back, and a 60-pair
    pool of 8-step segments on it that carries the dataset's metadata."""
    path = save_hdf5(make_dataset(n_episodes=6, length=30), folder / "toy.hdf5")
    dataset = load_hdf5(path)
    pool = action_sum_pool(dataset, n_pairs=60, seg=8, noise=0.1)
    pool.metadata = dataset_metadata(dataset)
    return path, dataset, pool
