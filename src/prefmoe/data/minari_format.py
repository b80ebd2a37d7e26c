"""Minari datasets on a local root: read their HDF5 directly, write them through minari (no jax, no network).

Layout (minari 0.5.4): `<root>/<namespace>/<name>-vN/data/metadata.json` and `main_data.hdf5`, one group
`episode_<i>` per episode with `observations` (T+1 rows: the reset observation, then one after each step),
`actions`, `rewards`, `terminations`, `truncations` (T rows) and `infos/*` (T+1 rows, the reset info first).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from prefmoe.atomic import read_json
from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.hdf5 import json_default
from prefmoe.data.hdf5_heap import check_global_heaps
from prefmoe.errors import PrefMoEError

METADATA_FILE = "metadata.json"
DATA_FILE = "main_data.hdf5"
PREFMOE_KEY = "prefmoe"
"""Key of metadata.json holding the OfflineDataset's own metadata (env id, recipe, ...)."""


def minari_dataset_dir(root: str | os.PathLike[str], dataset_id: str) -> Path:
    """The folder of `dataset_id` (`namespace/name-vN`) under a Minari root."""
    return Path(root) / dataset_id


def is_minari_dir(path: str | os.PathLike[str]) -> bool:
    return (Path(path) / "data" / METADATA_FILE).is_file()


def list_minari(root: str | os.PathLike[str]) -> list[tuple[str, Path]]:
    """(dataset id, folder) of every dataset under a Minari root, sorted by id."""
    root = Path(root)
    if not root.is_dir():
        return []
    found = [(str(meta.parent.parent.relative_to(root)), meta.parent.parent)
             for meta in root.glob(f"**/data/{METADATA_FILE}")]
    return sorted(found)


def load_minari(path: str | os.PathLike[str]) -> OfflineDataset:
    """Read a Minari dataset folder (the one holding `data/`) into D4RL's flat layout.

    Each episode group becomes one episode: observations[:-1] / observations[1:] give observations and
    next_observations, terminations and truncations give terminals and timeouts (an episode that ends with
    neither flag, e.g. a collection cut short, gets a timeout so its end stays an episode end). Infos with T+1
    rows drop the reset row so row t is the info returned by step t. Dict observations keep `observation` as
    the observations and put the other keys (`desired_goal`, ...) in infos, as D4RL's AntMaze does.
    """
    folder = Path(path)
    meta_path = folder / "data" / METADATA_FILE
    data_path = folder / "data" / DATA_FILE
    if not folder.exists():
        raise PrefMoEError(f"{folder}: no such Minari dataset folder")
    if not meta_path.is_file():
        raise PrefMoEError(f"{folder}: not a Minari dataset (no data/{METADATA_FILE})")
    meta = read_json(meta_path)
    data_format = meta.get("data_format", "hdf5")
    if data_format != "hdf5":
        raise PrefMoEError(f"{folder}: Minari data format {data_format!r} is not supported, only 'hdf5'")
    if not data_path.is_file():
        raise PrefMoEError(f"{folder}: missing data/{DATA_FILE}")

    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("obs", "next_obs", "actions", "rewards", "term", "trunc")}
    infos: dict[str, list[np.ndarray]] = {}
    check_global_heaps(data_path)  # a corrupt global heap makes libhdf5 loop forever reading it
    try:
        with h5py.File(data_path, "r") as f:
            names = sorted((k for k in f if k.startswith("episode_")), key=_episode_number)
            if not names:
                raise PrefMoEError(f"{data_path}: holds no episode_<i> groups")
            for name in names:
                _read_episode(f[name], f"{data_path}:{name}", parts, infos, first=name == names[0])
    except PrefMoEError:
        raise
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise PrefMoEError(f"{data_path}: not a readable Minari HDF5 file ({str(exc).splitlines()[0][:160]})"
                           ) from None

    metadata = _metadata(meta)
    return OfflineDataset(
        observations=np.concatenate(parts["obs"]),
        actions=np.concatenate(parts["actions"]),
        rewards=np.concatenate(parts["rewards"]),
        next_observations=np.concatenate(parts["next_obs"]),
        terminals=np.concatenate(parts["term"]),
        timeouts=np.concatenate(parts["trunc"]),
        infos={k: np.concatenate(v) for k, v in infos.items()},
        metadata=metadata,
        source=str(folder),
    )


def save_minari(dataset: OfflineDataset, root: str | os.PathLike[str], dataset_id: str, *,
                algorithm_name: str | None = None, description: str | None = None) -> Path:
    """Write `dataset` as Minari dataset `dataset_id` under `root` with minari.create_dataset_from_buffers.

    Needs next_observations[t] == observations[t + 1] inside every episode (Minari stores T+1 observations per
    episode). Terminals inside an episode (D4RL's AntMaze goal steps) are written as terminations inside it,
    which Minari does not check and `load_minari` reads back. The OfflineDataset's metadata goes to metadata.json
    under "prefmoe". Written in a temporary root
    and moved into place, so a failure leaves no partial dataset; an existing dataset is never overwritten.
    """
    import gymnasium as gym
    import minari

    root = Path(root)
    target = minari_dataset_dir(root, dataset_id)
    if target.exists():
        raise PrefMoEError(f"{target}: a Minari dataset with this id exists already; pick another id or version")
    buffers = list(_episode_buffers(dataset))
    box = {"low": -np.inf, "high": np.inf, "dtype": np.float32}
    obs_space = gym.spaces.Box(shape=(dataset.obs_dim,), **box)
    act_space = gym.spaces.Box(shape=(dataset.act_dim,), **box)
    root.mkdir(parents=True, exist_ok=True)
    tmp_root = Path(tempfile.mkdtemp(prefix=".minari-", dir=root))
    try:
        with _minari_root(tmp_root), warnings.catch_warnings():
            # minari warns about each optional field left empty (author, permalink, ...)
            warnings.simplefilter("ignore", UserWarning)
            created = minari.create_dataset_from_buffers(
                dataset_id=dataset_id, buffer=buffers, env=None, observation_space=obs_space,
                action_space=act_space, algorithm_name=algorithm_name, description=description,
                data_format="hdf5",
            )
            created.storage.update_metadata({PREFMOE_KEY: json.loads(json.dumps(dataset.metadata,
                                                                                default=json_default))})
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp_root / dataset_id, target)
    except ValueError as exc:
        raise PrefMoEError(f"{target}: minari refused the dataset ({exc})") from None
    finally:
        shutil.rmtree(tmp_root, ignore_errors=True)
    return target


# ----------------------------------------------------------------------------------------------- internals
def _episode_number(name: str) -> int:
    try:
        return int(name.removeprefix("episode_"))
    except ValueError:
        return -1


def _read_episode(group: Any, where: str, parts: dict[str, list[np.ndarray]],
                  infos: dict[str, list[np.ndarray]], first: bool) -> None:
    if not isinstance(group, h5py.Group):
        raise PrefMoEError(f"{where}: expected an episode group")
    missing = [k for k in ("observations", "actions", "rewards", "terminations", "truncations") if k not in group]
    if missing:
        raise PrefMoEError(f"{where}: missing key(s) {', '.join(missing)}")
    obs, extra = _observations(group["observations"], where)
    actions = group["actions"][()]
    if not isinstance(group["actions"], h5py.Dataset):
        raise PrefMoEError(f"{where}: dict or tuple actions are not supported")
    rewards = np.asarray(group["rewards"][()], dtype=np.float32)
    term = np.asarray(group["terminations"][()]).astype(bool)
    trunc = np.asarray(group["truncations"][()]).astype(bool)
    t = rewards.shape[0]
    for name, arr in (("actions", actions), ("terminations", term), ("truncations", trunc)):
        if arr.shape[0] != t:
            raise PrefMoEError(f"{where}: '{name}' has {arr.shape[0]} rows, 'rewards' has {t}")
    if obs.shape[0] != t + 1:
        raise PrefMoEError(f"{where}: 'observations' has {obs.shape[0]} rows, expected {t + 1} (T+1 for T steps)")
    if t == 0:
        return
    if not (term[-1] or trunc[-1]):
        trunc = trunc.copy()
        trunc[-1] = True
    parts["obs"].append(obs[:-1].reshape(t, -1))
    parts["next_obs"].append(obs[1:].reshape(t, -1))
    parts["actions"].append(np.asarray(actions).reshape(t, -1))
    parts["rewards"].append(rewards)
    parts["term"].append(term)
    parts["trunc"].append(trunc)

    ep_infos = dict(extra)
    if "infos" in group:
        for key, arr in _leaves(group["infos"]):
            if arr.shape[:1] == (t + 1,):
                arr = arr[1:]
            elif arr.shape[:1] != (t,):
                raise PrefMoEError(f"{where}: 'infos/{key}' has {arr.shape[:1] or 'no'} rows, expected {t} or {t + 1}")
            ep_infos[key] = arr
    if first:
        infos.update({k: [] for k in ep_infos})
    if set(ep_infos) != set(infos):
        raise PrefMoEError(f"{where}: infos keys {sorted(ep_infos)} differ from the first episode's {sorted(infos)}")
    for key, arr in ep_infos.items():
        infos[key].append(arr)


def _observations(node: Any, where: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(T+1, d) observations and, for dict observations, the other keys as (T, ...) infos."""
    if isinstance(node, h5py.Dataset):
        return node[()], {}
    leaves = dict(_leaves(node))
    if "observation" in leaves:
        obs = leaves.pop("observation")
        return obs, {k: v[:-1] for k, v in leaves.items()}
    if not leaves:
        raise PrefMoEError(f"{where}: 'observations' group is empty")
    rows = {v.shape[0] for v in leaves.values()}
    if len(rows) != 1:
        raise PrefMoEError(f"{where}: 'observations' parts have different row counts {sorted(rows)}")
    n = rows.pop()
    return np.concatenate([leaves[k].reshape(n, -1) for k in sorted(leaves)], axis=1), {}


def _leaves(group: Any) -> list[tuple[str, np.ndarray]]:
    out: list[tuple[str, np.ndarray]] = []

    def visit(name: str, obj: Any) -> None:
        if isinstance(obj, h5py.Dataset):
            out.append((name, obj[()]))

    group.visititems(visit)
    return out


def _metadata(meta: dict[str, Any]) -> dict[str, Any]:
    own = meta.get(PREFMOE_KEY)
    out: dict[str, Any] = {}
    env_id = _env_id(meta)
    if env_id is not None:
        out["env_id"] = env_id
    for key in ("dataset_id", "algorithm_name", "minari_version", "ref_min_score", "ref_max_score"):
        if meta.get(key) is not None:
            out[f"minari_{key.removeprefix('minari_')}"] = meta[key]
    if isinstance(own, dict):
        out.update(own)
    return out


def _env_id(meta: dict[str, Any]) -> str | None:
    spec = meta.get("env_spec")
    if isinstance(spec, str):
        with contextlib.suppress(json.JSONDecodeError):
            spec = json.loads(spec)
    return str(spec["id"]) if isinstance(spec, dict) and spec.get("id") else None


def _episode_buffers(dataset: OfflineDataset) -> Iterator[Any]:
    from minari.data_collector import EpisodeBuffer

    for i in range(dataset.n_episodes):
        sl = dataset.episode_slice(i)
        obs, next_obs = dataset.observations[sl], dataset.next_observations[sl]
        if not np.array_equal(obs[1:], next_obs[:-1]):
            t = int(np.flatnonzero((obs[1:] != next_obs[:-1]).any(axis=1))[0])
            raise PrefMoEError(
                f"{dataset.source}: episode {i} step {t}: next_observations differ from the next step's "
                "observations, which Minari's T+1 layout cannot hold"
            )
        trunc = dataset.timeouts[sl].copy()
        if not (trunc[-1] or dataset.terminals[sl][-1]):
            trunc[-1] = True
        # Minari's infos have a reset row first; the reset info is unknown here, so it is zeros.
        infos = {k: np.concatenate([np.zeros_like(v[sl][:1]), v[sl]]) for k, v in dataset.infos.items()}
        yield EpisodeBuffer(
            id=i, observations=np.concatenate([obs, next_obs[-1:]]), actions=dataset.actions[sl],
            rewards=dataset.rewards[sl], terminations=dataset.terminals[sl], truncations=trunc,
            infos=infos or None,
        )


@contextlib.contextmanager
def _minari_root(root: Path) -> Iterator[None]:
    """minari finds its root only through MINARI_DATASETS_PATH; point it at `root` for one call."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old

