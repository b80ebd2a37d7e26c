"""D4RL-layout files broken in known ways, written by the tests that read them."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from prefmoe.data.dataset import FIELDS
from prefmoe.data.hdf5 import save_hdf5
from tests.conftest import make_dataset


def write_raw(path: Path, drop: str | None = None, override: dict[str, np.ndarray] | None = None) -> Path:
    """A 30-transition D4RL-layout file written with h5py directly (no validation), minus `drop`."""
    ds = make_dataset(n_episodes=3, length=10)
    with h5py.File(path, "w") as f:
        for name in FIELDS:
            if name != drop:
                f.create_dataset(name, data=(override or {}).get(name, getattr(ds, name)))
    return path


def write_truncated(path: Path, keep: float = 0.5) -> Path:
    """A real file cut to `keep` of its bytes."""
    save_hdf5(make_dataset(n_episodes=20, length=50), path)
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    return path


def write_non_finite(path: Path, field: str, value: float, row: int = 4) -> Path:
    """A raw file whose `field` holds one `value` (NaN, inf) at `row`."""
    arr = getattr(make_dataset(n_episodes=3, length=10), field).copy()
    arr.reshape(len(arr), -1)[row, 0] = value
    return write_raw(path, override={field: arr})
