"""Every file a run writes gets the mode the umask gives, like metrics.csv always did (mkstemp made the rest 0600)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from prefmoe.cli.main import main
from prefmoe.data.hdf5 import load_hdf5, save_hdf5
from prefmoe.prefs.pool import dataset_metadata
from tests.conftest import make_dataset
from tests.rl.conftest import hopper_random_dataset
from tests.training.planted import action_sum_pool


@pytest.fixture
def umask_022() -> Iterator[None]:
    old = os.umask(0o022)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
    os.umask(old)


def _modes(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_mode & 0o777 for p in folder.rglob("*") if p.is_file()}


def test_every_file_of_reward_and_policy_runs_and_their_inputs_is_0644_under_umask_022(tmp_path, umask_022):
    toy = save_hdf5(make_dataset(n_episodes=6, length=30), tmp_path / "toy.hdf5")
    ds = load_hdf5(toy)
    pool = action_sum_pool(ds, n_pairs=60, seg=8, noise=0.1)
    pool.metadata = dataset_metadata(ds)
    pool.save(tmp_path / "p.pool")
    assert main(["reward", "train", "--dataset", str(toy), "--labels", str(tmp_path / "p.pool"), "--out",
                 str(tmp_path / "reward"), "--model", "mr", "--preset", "smoke", "--epochs", "1", "--device", "cpu",
                 "--quiet"]) == 0
    assert main(["relabel", str(tmp_path / "reward"), "--dataset", str(toy), "--out", str(tmp_path / "r.hdf5"),
                 "--quiet"]) == 0
    assert main(["labels", "export-csv", str(tmp_path / "p.pool"), "--out", str(tmp_path / "p.csv")]) == 0
    hopper = save_hdf5(hopper_random_dataset(300), tmp_path / "hopper.hdf5")
    assert main(["policy", "train", "--dataset", str(hopper), "--out", str(tmp_path / "policy"), "--preset", "smoke",
                 "--steps", "5", "--final-episodes", "1", "--quiet"]) == 0
    modes = _modes(tmp_path)
    assert {"reward/config.json", "reward/checkpoints/best.safetensors", "reward/checkpoints/best.json",
            "reward/metrics.csv", "reward/summary.json", "policy/config.json", "policy/result.json",
            "policy/policy.safetensors", "policy/metrics.csv", "r.hdf5", "p.pool", "p.csv"} <= set(modes)
    assert {name: mode for name, mode in modes.items() if mode != 0o644} == {}
