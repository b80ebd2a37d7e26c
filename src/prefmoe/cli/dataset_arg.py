"""The `--dataset` argument every command shares: a path, a Minari folder or a task name."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from prefmoe.data.dataset import OfflineDataset

DATASET_HELP = "dataset: a D4RL-layout .hdf5 file, a Minari folder, or a task name (looked up in PREFMOE_DATA)"


def open_dataset(name_or_path: str) -> OfflineDataset:
    """The dataset a `--dataset` argument names, found through PREFMOE_DATA and the cache."""
    from prefmoe.data.locate import DataLocator, load_dataset

    return load_dataset(DataLocator.from_env(os.environ).resolve(name_or_path))
