"""D4RL-layout HDF5: the D4RL keys, `infos/*` datasets, `metadata/*` datasets and file attributes."""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from prefmoe.atomic import write_bytes
from prefmoe.data.dataset import FIELDS, OfflineDataset
from prefmoe.data.hdf5_heap import check_global_heaps
from prefmoe.errors import PrefMoEError, first_line


def load_hdf5(path: str | os.PathLike[str]) -> OfflineDataset:
    """Read a D4RL-layout file. Missing, truncated or corrupt files and missing keys raise PrefMoEError.

    D4RL's maze files (AntMaze, Maze2D: they hold `infos/goal`) leave `next_observations` out: the next row holds
    it. They are read as D4RL's `qlearning_dataset` reads them, the next row's observation being the next
    observation, except after a timeout and at the last row, where the successor is not in the file and the
    observation itself stands in (D4RL drops those rows instead; here they stay so that row indices keep the
    file's order, and a learner sees about one such self-loop per 1000 rows). A terminal is then always followed by
    its trajectory (AntMaze's goal terminals), so only timeouts end episodes; metadata `next_observations` records
    that they were derived. Any other file without `next_observations` is refused: there a terminal may be a fall
    followed by a reset, which the next row cannot tell.
    """
    path = Path(path)
    if not path.exists():
        raise PrefMoEError(f"{path}: no such file")
    if not path.is_file():
        raise PrefMoEError(f"{path}: not a file")
    check_global_heaps(path)  # a corrupt global heap makes libhdf5 loop forever in the attribute reads below
    try:
        with h5py.File(path, "r") as f:
            derive_next = "next_observations" not in f and "observations" in f and "infos/goal" in f
            stored = [k for k in FIELDS if not (derive_next and k == "next_observations")]
            missing = [k for k in stored if k not in f]
            if missing:
                raise PrefMoEError(f"{path}: missing D4RL key(s) {', '.join(missing)}")
            arrays = {k: _read(f, k, path) for k in stored}
            infos = {}
            if "infos" in f:
                for k, v in f["infos"].items():
                    if isinstance(v, h5py.Dataset):
                        infos[k] = _read(f, f"infos/{k}", path)
            metadata: dict[str, Any] = {k: _attr(v) for k, v in f.attrs.items()}
            if isinstance(f.get("metadata"), h5py.Group):
                for k, v in _small_datasets(f["metadata"]):
                    metadata.setdefault(k, _attr(v))
    except PrefMoEError:
        raise
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise PrefMoEError(f"{path}: not a readable HDF5 file ({first_line(exc)})") from None
    if derive_next:
        arrays["next_observations"] = _next_from_rows(arrays["observations"], arrays["timeouts"], path)
        metadata["next_observations"] = ("derived from the next row (the file has none); the observation itself "
                                         "after a timeout and at the last row")
    return OfflineDataset(**arrays, infos=infos, metadata=metadata, source=str(path))


def _next_from_rows(obs: np.ndarray, timeouts: np.ndarray, path: Path) -> np.ndarray:
    """(N, obs_dim) next observations of a file that stores none: the next row's, or the row's own where the
    successor is not in the file (after a timeout, at the last row)."""
    obs, timeouts = np.asarray(obs), np.asarray(timeouts).reshape(-1)
    if obs.ndim != 2 or timeouts.shape[0] != obs.shape[0] or obs.shape[0] == 0:
        raise PrefMoEError(f"{path}: field 'observations' (shape {obs.shape}) and 'timeouts' ({timeouts.shape[0]} "
                           f"rows) cannot give next observations")
    nxt = obs.copy()
    follows = ~timeouts[:-1].astype(bool)  # (N - 1,) the next row continues this one
    nxt[:-1][follows] = obs[1:][follows]
    return nxt


def save_hdf5(dataset: OfflineDataset, path: str | os.PathLike[str], compression: str | None = "gzip") -> Path:
    """Write `dataset` atomically in D4RL's layout; metadata goes to file attributes (JSON for non-scalars).

    The file is made in memory and written as bytes: HDF5 writing straight into a full disk crashes the process.
    """
    path = Path(path)
    image = io.BytesIO()
    try:
        with h5py.File(image, "w") as f:
            # fletcher32: a checksum per chunk, so a flipped byte is a read error rather than a silently wrong value
            for name in FIELDS:
                f.create_dataset(name, data=getattr(dataset, name), compression=compression, fletcher32=True)
            for key, arr in dataset.infos.items():
                f.create_dataset(f"infos/{key}", data=np.asarray(arr), compression=compression, fletcher32=True)
            for key, value in dataset.metadata.items():
                f.attrs[key] = _to_attr(value)
    except (OSError, TypeError) as exc:
        raise PrefMoEError(f"{path}: cannot write the dataset ({first_line(exc)})") from None
    write_bytes(path, image.getvalue(), what="the dataset")
    return path


# D4RL's `metadata/` group also holds the behaviour policy's weights; only small values are metadata.
_MAX_METADATA_SIZE = 64


def _small_datasets(group: h5py.Group) -> list[tuple[str, Any]]:
    """(relative path, value) of every dataset under `group` with at most _MAX_METADATA_SIZE elements."""
    found: list[tuple[str, Any]] = []

    def visit(name: str, obj: Any) -> None:
        if isinstance(obj, h5py.Dataset) and obj.size <= _MAX_METADATA_SIZE:
            found.append((name, obj[()]))

    group.visititems(visit)
    return found


def _read(f: h5py.File, key: str, path: Path) -> np.ndarray:
    if not isinstance(f[key], h5py.Dataset):
        raise PrefMoEError(f"{path}: '{key}' is a group, expected a dataset of one row per transition")
    try:
        return f[key][()]
    except (OSError, ValueError, RuntimeError) as exc:
        raise PrefMoEError(f"{path}: field '{key}' cannot be read, the file is truncated or corrupt "
                           f"({first_line(exc)})") from None


def _attr(value: Any) -> Any:
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return [_attr(v) for v in value] if value.dtype.kind in "SOU" else value.tolist()
    if isinstance(value, str) and value == "null":
        return None
    if isinstance(value, str) and value[:1] in ("[", "{"):
        try:
            return json.loads(value)
        except json.JSONDecodeError:
            return value
    return value


def _to_attr(value: Any) -> Any:
    if isinstance(value, str | int | float | bool | np.generic):
        return value
    return json.dumps(value, default=json_default)


def json_default(value: Any) -> Any:
    """JSON for numpy values (lists), sets (sorted lists) and anything else (its str)."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, set | frozenset):
        return sorted(value, key=str)
    return str(value)
