"""Minari datasets on a local root: written through minari, read back from their HDF5."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from prefmoe.data.dataset import FIELDS, OfflineDataset
from prefmoe.data.minari_format import is_minari_dir, list_minari, load_minari, minari_dataset_dir, save_minari
from prefmoe.errors import PrefMoEError
from tests.conftest import make_dataset


def _toy() -> OfflineDataset:
    ds = make_dataset(n_episodes=4, length=6)
    ds.infos["success"] = np.arange(len(ds)) % 5 == 0
    ds.metadata.update(recipe="toy recipe", evals=[[1, 2.0]])
    return ds


def test_round_trip_through_minari_keeps_every_field(tmp_path: Path) -> None:
    ds = _toy()
    folder = save_minari(ds, tmp_path, "prefmoe/toy-v0", algorithm_name="random")
    assert folder == minari_dataset_dir(tmp_path, "prefmoe/toy-v0")
    back = load_minari(folder)
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(back, name), getattr(ds, name))
    np.testing.assert_array_equal(back.infos["success"], ds.infos["success"])
    assert back.fingerprint() == ds.fingerprint()
    assert back.metadata["recipe"] == "toy recipe"
    assert back.metadata["evals"] == [[1, 2.0]]
    assert back.metadata["minari_dataset_id"] == "prefmoe/toy-v0"
    assert back.metadata["minari_algorithm_name"] == "random"


def test_written_layout_is_minaris(tmp_path: Path) -> None:
    folder = save_minari(_toy(), tmp_path, "prefmoe/toy-v0")
    meta = json.loads((folder / "data" / "metadata.json").read_text())
    assert meta["total_episodes"] == 4
    assert meta["total_steps"] == 24
    with h5py.File(folder / "data" / "main_data.hdf5", "r") as f:
        ep = f["episode_0"]
        assert ep["observations"].shape == (7, 5)
        assert ep["actions"].shape == (6, 2)
        assert ep["rewards"].shape == (6,)
        assert ep["infos/success"].shape == (7,)


def test_minari_itself_loads_what_was_written(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import minari

    save_minari(_toy(), tmp_path, "prefmoe/toy-v0")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    loaded = minari.load_dataset("prefmoe/toy-v0")
    assert loaded.total_episodes == 4
    assert loaded.total_steps == 24


def test_save_restores_the_minari_environment_variable(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    monkeypatch.setenv("MINARI_DATASETS_PATH", "/somewhere/else")
    save_minari(_toy(), tmp_path, "prefmoe/toy-v0")
    assert os.environ["MINARI_DATASETS_PATH"] == "/somewhere/else"


def test_save_leaves_only_the_dataset_under_the_root(tmp_path: Path) -> None:
    save_minari(_toy(), tmp_path, "prefmoe/toy-v0")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["prefmoe"]
    assert list_minari(tmp_path) == [("prefmoe/toy-v0", tmp_path / "prefmoe" / "toy-v0")]
    assert is_minari_dir(tmp_path / "prefmoe" / "toy-v0")


def test_save_refuses_an_existing_dataset(tmp_path: Path) -> None:
    save_minari(_toy(), tmp_path, "prefmoe/toy-v0")
    with pytest.raises(PrefMoEError, match="exists already"):
        save_minari(_toy(), tmp_path, "prefmoe/toy-v0")


def test_save_refuses_next_observations_minari_cannot_hold(tmp_path: Path) -> None:
    ds = _toy()
    next_obs = ds.next_observations.copy()
    next_obs[2] += 1.0
    bad = OfflineDataset(ds.observations, ds.actions, ds.rewards, next_obs, ds.terminals, ds.timeouts,
                         source="odd.hdf5")
    with pytest.raises(PrefMoEError, match="odd.hdf5: episode 0 step 2: next_observations differ"):
        save_minari(bad, tmp_path, "prefmoe/toy-v0")
    assert list(tmp_path.iterdir()) == []


def test_an_episode_without_an_end_flag_gets_a_timeout(tmp_path: Path) -> None:
    ds = make_dataset(n_episodes=2, length=5)
    timeouts = ds.timeouts.copy()
    timeouts[-1] = False
    terminals = ds.terminals.copy()
    terminals[-1] = False
    cut = OfflineDataset(ds.observations, ds.actions, ds.rewards, ds.next_observations, terminals, timeouts)
    back = load_minari(save_minari(cut, tmp_path, "prefmoe/cut-v0"))
    assert back.n_episodes == 2
    assert back.timeouts[-1]


def _episode(f: h5py.File, i: int, t: int, obs_dim: int = 3, dict_obs: bool = False) -> None:
    g = f.create_group(f"episode_{i}")
    obs = np.arange((t + 1) * obs_dim, dtype=np.float32).reshape(t + 1, obs_dim) + 100 * i
    if dict_obs:
        g["observations/observation"] = obs
        g["observations/desired_goal"] = np.full((t + 1, 2), i, np.float32)
    else:
        g["observations"] = obs
    g["actions"] = np.zeros((t, 1), np.float32)
    g["rewards"] = np.ones(t)
    g["terminations"] = np.zeros(t, bool)
    g["truncations"] = np.eye(t, dtype=bool)[-1]
    g["infos/success"] = np.arange(t + 1) == t


def _hand_written(root: Path, dict_obs: bool = False) -> Path:
    """A Minari dataset written with h5py the way minari lays it out (episodes stored out of order)."""
    folder = root / "ns" / "hand-v1"
    (folder / "data").mkdir(parents=True)
    meta = {"dataset_id": "ns/hand-v1", "data_format": "hdf5", "total_episodes": 11,
            "env_spec": json.dumps({"id": "Hand-v0"})}
    (folder / "data" / "metadata.json").write_text(json.dumps(meta))
    with h5py.File(folder / "data" / "main_data.hdf5", "w") as f:
        for i in (10, 2, 0, 1, 3, 4, 5, 6, 7, 8, 9):
            _episode(f, i, t=3 + i, dict_obs=dict_obs)
    return folder


def test_episodes_are_read_in_numeric_order(tmp_path: Path) -> None:
    ds = load_minari(_hand_written(tmp_path))
    assert ds.n_episodes == 11
    np.testing.assert_array_equal(ds.episode_lengths, np.arange(11) + 3)
    assert ds.observations[ds.episode_starts[10], 0] == 1000
    assert ds.metadata["env_id"] == "Hand-v0"


def test_observations_split_into_observations_and_next_observations(tmp_path: Path) -> None:
    ds = load_minari(_hand_written(tmp_path))
    np.testing.assert_array_equal(ds.observations[1], ds.next_observations[0])
    np.testing.assert_array_equal(ds.next_observations[2], np.arange(9, 12))


def test_infos_drop_the_reset_row(tmp_path: Path) -> None:
    ds = load_minari(_hand_written(tmp_path))
    first = ds.episode(0)
    np.testing.assert_array_equal(first["infos/success"], [False, False, True])


def test_dict_observations_keep_observation_and_move_goals_to_infos(tmp_path: Path) -> None:
    ds = load_minari(_hand_written(tmp_path, dict_obs=True))
    assert ds.obs_dim == 3
    assert ds.infos["desired_goal"].shape == (ds.n_transitions, 2)
    np.testing.assert_array_equal(ds.episode(4)["infos/desired_goal"][:, 0], 4)


def test_missing_folder_and_missing_metadata_are_reported(tmp_path: Path) -> None:
    with pytest.raises(PrefMoEError, match="no such Minari dataset folder"):
        load_minari(tmp_path / "absent")
    with pytest.raises(PrefMoEError, match=r"not a Minari dataset \(no data/metadata.json\)"):
        load_minari(tmp_path)


def test_bad_metadata_json_is_reported(tmp_path: Path) -> None:
    folder = _hand_written(tmp_path)
    (folder / "data" / "metadata.json").write_text("{not json")
    with pytest.raises(PrefMoEError, match=r"metadata\.json: not valid JSON"):
        load_minari(folder)


def test_unsupported_data_format_is_reported(tmp_path: Path) -> None:
    folder = _hand_written(tmp_path)
    (folder / "data" / "metadata.json").write_text(json.dumps({"data_format": "arrow"}))
    with pytest.raises(PrefMoEError, match="'arrow' is not supported"):
        load_minari(folder)


def test_corrupt_main_data_is_reported(tmp_path: Path) -> None:
    folder = _hand_written(tmp_path)
    (folder / "data" / "main_data.hdf5").write_bytes(b"garbage" * 50)
    with pytest.raises(PrefMoEError, match=r"main_data\.hdf5: not a readable Minari HDF5 file"):
        load_minari(folder)


def test_wrong_observation_rows_name_the_episode(tmp_path: Path) -> None:
    folder = _hand_written(tmp_path)
    with h5py.File(folder / "data" / "main_data.hdf5", "a") as f:
        del f["episode_2/observations"]
        f["episode_2/observations"] = np.zeros((5, 3), np.float32)
    with pytest.raises(PrefMoEError, match=r"episode_2: 'observations' has 5 rows, expected 6"):
        load_minari(folder)


def test_missing_episode_key_is_named(tmp_path: Path) -> None:
    folder = _hand_written(tmp_path)
    with h5py.File(folder / "data" / "main_data.hdf5", "a") as f:
        del f["episode_3/rewards"]
    with pytest.raises(PrefMoEError, match=r"episode_3: missing key\(s\) rewards"):
        load_minari(folder)


def test_nan_in_a_minari_episode_names_the_folder_and_field(tmp_path: Path) -> None:
    folder = _hand_written(tmp_path)
    with h5py.File(folder / "data" / "main_data.hdf5", "a") as f:
        f["episode_1/rewards"][0] = np.nan
    with pytest.raises(PrefMoEError, match=r"hand-v1: field 'rewards' holds 1 non-finite values"):
        load_minari(folder)
