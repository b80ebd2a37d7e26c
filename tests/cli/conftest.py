"""What the CLI tests share: one torch thread, a small Hopper dataset (its runs can be evaluated), toy files."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from prefmoe.data.hdf5 import load_hdf5, save_hdf5
from prefmoe.prefs.pool import dataset_metadata
from tests.conftest import make_dataset
from tests.rl.conftest import hopper_random_dataset
from tests.training.planted import action_sum_pool


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the 2 shared cores: two threads spin against other processes
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def hopper_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_hdf5(hopper_random_dataset(600), tmp_path_factory.mktemp("data") / "hopper-random.hdf5")


def write_toy_files(folder: Path, n_episodes: int = 6, length: int = 30, n_pairs: int = 60, seg: int = 8
                    ) -> tuple[Path, Path]:
    """(toy.hdf5, p.pool) in `folder`: random transitions, pairs labeled by the larger action sum, 10% flipped."""
    data = save_hdf5(make_dataset(n_episodes=n_episodes, length=length), folder / "toy.hdf5")
    ds = load_hdf5(data)
    pool = action_sum_pool(ds, n_pairs=n_pairs, seg=seg, noise=0.1)
    pool.metadata = dataset_metadata(ds)
    pool.save(folder / "p.pool")
    return data, folder / "p.pool"


@pytest.fixture(scope="module")
def toy_files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return write_toy_files(tmp_path_factory.mktemp("toy"))
