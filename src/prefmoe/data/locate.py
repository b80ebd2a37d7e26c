"""Where a task's dataset file is: an explicit path, the data folders of a search path, then the build cache.

A data folder holds `<task>.hdf5` or `<alias>.hdf5` files (`hopper-medium-replay.hdf5`,
`hopper-medium-replay-v2.hdf5`) or Minari dataset folders. The cache holds built files under `datasets/`, keyed
by task, recipe, seed and package version (`cache_path`), so a changed recipe or release never reuses a stale
file. Only `DataLocator.from_env` reads environment variables; the library takes folders as arguments.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from prefmoe import __version__
from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.hdf5 import load_hdf5
from prefmoe.data.minari_format import is_minari_dir, list_minari, load_minari, minari_dataset_dir
from prefmoe.envs.tasks import TaskSpec, get_task
from prefmoe.errors import PrefMoEError

HDF5_SUFFIXES = (".hdf5", ".h5")
MINARI_PREFIX = "minari:"
DEFAULT_CACHE = "~/.cache/prefmoe"


def cache_path(cache_dir: Path, task: str, recipe_id: str, seed: int) -> Path:
    """The cache file a build of `task` with recipe `recipe_id` and `seed` writes under this package version."""
    return Path(cache_dir) / "datasets" / f"{task}--{recipe_id}--seed{seed}--v{__version__}.hdf5"


def parse_cache_name(name: str) -> tuple[str, str, int, str] | None:
    """(task, recipe_id, seed, version) of a cache file name, or None if it is not one."""
    stem = name.removesuffix(".hdf5")
    parts = stem.split("--")
    if len(parts) != 4 or not parts[2].startswith("seed") or not parts[3].startswith("v"):
        return None
    try:
        seed = int(parts[2].removeprefix("seed"))
    except ValueError:
        return None
    return parts[0], parts[1], seed, parts[3].removeprefix("v")


def load_dataset(path: str | os.PathLike[str]) -> OfflineDataset:
    """Open a D4RL-layout HDF5 file or a Minari dataset folder."""
    path = Path(path)
    if path.is_dir():
        if is_minari_dir(path):
            return load_minari(path)
        raise PrefMoEError(f"{path}: a folder, but not a Minari dataset (no data/metadata.json)")
    return load_hdf5(path)


@dataclass(frozen=True)
class DataLocator:
    """Folders searched for datasets, in order, and the cache folder of built ones."""

    search_path: tuple[Path, ...] = ()
    """Data folders, searched in order (the CLI takes them from PREFMOE_DATA, colon-separated)."""
    cache_dir: Path = field(default_factory=lambda: Path(DEFAULT_CACHE).expanduser())
    """The user cache (PREFMOE_CACHE; default ~/.cache/prefmoe); built datasets live in its `datasets/`."""
    minari_root: Path | None = None
    """A Minari datasets root (MINARI_DATASETS_PATH): `minari:<namespace>/<name>-vN` names a dataset there."""

    @classmethod
    def from_env(cls, environ: Mapping[str, str]) -> DataLocator:
        """PREFMOE_DATA (colon-separated folders), PREFMOE_CACHE and MINARI_DATASETS_PATH from `environ`.

        Only the CLI passes os.environ; the library takes a locator built from arguments.
        """
        folders = tuple(Path(p).expanduser() for p in environ.get("PREFMOE_DATA", "").split(os.pathsep) if p)
        cache = Path(environ.get("PREFMOE_CACHE") or DEFAULT_CACHE).expanduser()
        minari = environ.get("MINARI_DATASETS_PATH")
        return cls(search_path=folders, cache_dir=cache, minari_root=Path(minari).expanduser() if minari else None)

    @property
    def datasets_dir(self) -> Path:
        return self.cache_dir / "datasets"

    def resolve(self, name_or_path: str | os.PathLike[str], recipe_id: str | None = None,
                seed: int | None = None) -> Path:
        """The file for a path or a task name (or alias).

        `minari:<namespace>/<name>-vN` names a dataset under the Minari root. A task is looked up in the search
        path's folders, then in the cache; there, with `recipe_id` and `seed` only the exact `cache_path`
        counts, without them the newest file built by this package version.
        """
        text = os.fspath(name_or_path)
        if text.startswith(MINARI_PREFIX):
            return self._minari(text.removeprefix(MINARI_PREFIX))
        path = Path(text).expanduser()
        if _looks_like_path(text):
            if path.exists():
                return path
            raise PrefMoEError(f"{path}: no such file")
        try:
            task = get_task(text)
        except PrefMoEError as exc:
            raise PrefMoEError(f"{text!r} is neither a file nor a known task: {exc}") from None
        looked: list[str] = []
        for folder in self.search_path:
            for name in _file_names(task):
                candidate = folder / name
                if candidate.exists():
                    return candidate
            looked.append(str(folder))
        cached = self._cached(task, recipe_id, seed)
        if cached is not None:
            return cached
        looked.append(str(self.datasets_dir))
        hint = (f", or build it with `prefmoe data build {task.name}`" if task.builder
                else f" ({task.builder_note or 'no builder exists for it'})")
        names = " or ".join(n for n in _file_names(task) if n.endswith(".hdf5"))
        raise PrefMoEError(
            f"no dataset for task {task.name} (looked for {names} in "
            f"{', '.join(looked)}); set PREFMOE_DATA to a folder holding it or pass a path{hint}"
        )

    def _minari(self, dataset_id: str) -> Path:
        if self.minari_root is None:
            raise PrefMoEError(f"{MINARI_PREFIX}{dataset_id}: no Minari root; set MINARI_DATASETS_PATH")
        folder = minari_dataset_dir(self.minari_root, dataset_id)
        if not is_minari_dir(folder):
            known = ", ".join(i for i, _ in list_minari(self.minari_root)) or "none"
            raise PrefMoEError(f"{folder}: no Minari dataset {dataset_id!r} under {self.minari_root} (found: {known})")
        return folder

    def _cached(self, task: TaskSpec, recipe_id: str | None, seed: int | None) -> Path | None:
        if recipe_id is not None and seed is not None:
            exact = cache_path(self.cache_dir, task.name, recipe_id, seed)
            return exact if exact.is_file() else None
        if not self.datasets_dir.is_dir():
            return None
        current = []
        for f in self.datasets_dir.glob(f"{task.name}--*.hdf5"):
            parsed = parse_cache_name(f.name)
            if (parsed is not None and parsed[0] == task.name and parsed[3] == __version__
                    and (recipe_id is None or parsed[1] == recipe_id) and (seed is None or parsed[2] == seed)):
                current.append(f)
        return max(current, key=lambda f: (f.stat().st_mtime, f.name)) if current else None

    def list(self) -> list[tuple[str | None, Path, str]]:
        """(task or None, path, where) of every dataset in the search path and the cache.

        `where` is `PREFMOE_DATA[i]` for the i-th search folder, `MINARI_DATASETS_PATH (minari:<id>)` for the
        Minari root, `cache`, or `cache (stale: vX)` for a file built by another package version (never used
        by `resolve`).
        """
        rows: list[tuple[str | None, Path, str]] = []
        for i, folder in enumerate(self.search_path):
            if not folder.is_dir():
                continue
            where = f"PREFMOE_DATA[{i}]"
            for f in sorted(folder.iterdir()):
                if f.is_file() and f.suffix in HDF5_SUFFIXES:
                    rows.append((_task_of(f.stem), f, where))
            for dataset_id, folder_path in list_minari(folder):
                rows.append((_task_of(Path(dataset_id).name), folder_path, f"{where} (minari)"))
        if self.minari_root is not None:
            for dataset_id, folder_path in list_minari(self.minari_root):
                where = f"MINARI_DATASETS_PATH ({MINARI_PREFIX}{dataset_id})"
                rows.append((_task_of(Path(dataset_id).name), folder_path, where))
        if self.datasets_dir.is_dir():
            for f in sorted(self.datasets_dir.glob("*.hdf5")):
                parsed = parse_cache_name(f.name)
                if parsed is None:
                    rows.append((_task_of(f.stem), f, "cache"))
                else:
                    stale = "" if parsed[3] == __version__ else f" (stale: v{parsed[3]})"
                    rows.append((_task_of(parsed[0]), f, f"cache{stale}"))
        return rows


def _looks_like_path(text: str) -> bool:
    return os.sep in text or text.endswith(HDF5_SUFFIXES) or text.startswith((".", "~")) or Path(text).exists()


def _file_names(task: TaskSpec) -> list[str]:
    return [f"{name}{suffix}" for name in (task.name, *task.aliases) for suffix in HDF5_SUFFIXES]


def _task_of(stem: str) -> str | None:
    try:
        return get_task(stem).name
    except PrefMoEError:
        return None
