"""D4RL-layout HDF5: round trips, D4RL's metadata group, and every kind of bad file."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from prefmoe.data.dataset import FIELDS
from prefmoe.data.hdf5 import load_hdf5, save_hdf5
from prefmoe.errors import PrefMoEError
from tests.conftest import make_dataset
from tests.data.bad_files import write_non_finite, write_raw, write_truncated


def test_round_trip_keeps_arrays_infos_and_metadata(tmp_path: Path) -> None:
    ds = make_dataset()
    ds.infos["success"] = np.arange(len(ds)) % 5 == 0
    ds.infos["goal"] = np.ones((len(ds), 2), np.float32)
    ds.metadata.update(recipe="r1", evals=[[10000, 1.5], [20000, 3.0]], medium_step=170000, ratio=0.5,
                       flag=True, nested={"a": [1, 2]}, nothing=None)
    path = save_hdf5(ds, tmp_path / "toy.hdf5")
    back = load_hdf5(path)
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(back, name), getattr(ds, name))
        assert getattr(back, name).dtype == getattr(ds, name).dtype
    np.testing.assert_array_equal(back.infos["success"], ds.infos["success"])
    np.testing.assert_array_equal(back.infos["goal"], ds.infos["goal"])
    assert back.metadata == ds.metadata
    assert back.fingerprint() == ds.fingerprint()
    assert back.source == str(path)


def test_metadata_non_scalars_are_json_attributes(tmp_path: Path) -> None:
    ds = make_dataset()
    ds.metadata["evals"] = [[1, 2.0]]
    path = save_hdf5(ds, tmp_path / "toy.hdf5")
    with h5py.File(path, "r") as f:
        assert f.attrs["evals"] == "[[1, 2.0]]"
        assert f.attrs["env_id"] == "Toy-v0"


def test_save_leaves_no_temporary_files(tmp_path: Path) -> None:
    save_hdf5(make_dataset(), tmp_path / "toy.hdf5")
    assert [p.name for p in tmp_path.iterdir()] == ["toy.hdf5"]


def test_save_is_uncompressed_when_asked(tmp_path: Path) -> None:
    path = save_hdf5(make_dataset(), tmp_path / "toy.hdf5", compression=None)
    with h5py.File(path, "r") as f:
        assert f["observations"].compression is None


def test_d4rl_metadata_group_is_read_into_metadata(tmp_path: Path) -> None:
    path = write_raw(tmp_path / "d4rl.hdf5")
    with h5py.File(path, "a") as f:
        f["metadata/algorithm"] = np.bytes_("SAC")
        f["metadata/iteration"] = 5
        f["metadata/policy/nonlinearity"] = np.bytes_("relu")
        f["metadata/policy/fc0/weight"] = np.zeros((256, 17), np.float32)  # policy weights: not metadata
        f.attrs["algorithm"] = "attribute wins"
    ds = load_hdf5(path)
    assert ds.metadata["algorithm"] == "attribute wins"
    assert ds.metadata["iteration"] == 5
    assert ds.metadata["policy/nonlinearity"] == "relu"
    assert "policy/fc0/weight" not in ds.metadata


def test_missing_file_names_the_path(tmp_path: Path) -> None:
    with pytest.raises(PrefMoEError, match=r"nope\.hdf5: no such file"):
        load_hdf5(tmp_path / "nope.hdf5")


def test_a_folder_is_not_a_file(tmp_path: Path) -> None:
    with pytest.raises(PrefMoEError, match="not a file"):
        load_hdf5(tmp_path)


def test_truncated_file_is_reported(tmp_path: Path) -> None:
    path = write_truncated(tmp_path / "cut.hdf5")
    with pytest.raises(PrefMoEError, match=r"cut\.hdf5: .*(truncated|not a readable HDF5)") as info:
        load_hdf5(path)
    assert "\n" not in str(info.value)


def test_non_hdf5_bytes_are_reported(tmp_path: Path) -> None:
    path = tmp_path / "junk.hdf5"
    path.write_bytes(b"this is not an HDF5 file\n" * 100)
    with pytest.raises(PrefMoEError, match=r"junk\.hdf5: not a readable HDF5 file"):
        load_hdf5(path)


def test_empty_file_is_reported(tmp_path: Path) -> None:
    path = tmp_path / "empty.hdf5"
    path.write_bytes(b"")
    with pytest.raises(PrefMoEError, match=r"empty\.hdf5: not a readable HDF5 file"):
        load_hdf5(path)


@pytest.mark.parametrize("compression", ["gzip", None])
def test_corrupt_chunk_is_reported(tmp_path: Path, compression: str | None) -> None:
    # uncompressed too: the per-chunk checksum catches bytes that would otherwise read as wrong numbers
    path = save_hdf5(make_dataset(n_episodes=20, length=50), tmp_path / "flip.hdf5", compression=compression)
    with h5py.File(path, "r") as f:
        offset = f["observations"].id.get_chunk_info(0).byte_offset
    data = bytearray(path.read_bytes())
    data[offset + 8: offset + 12] = b"\x00\x00\x80\x3f"  # a plausible float32 (1.0)
    path.write_bytes(bytes(data))
    with pytest.raises(PrefMoEError, match=r"flip\.hdf5: field 'observations' cannot be read"):
        load_hdf5(path)


def test_a_d4rl_maze_file_without_next_observations_reads_them_from_the_next_row(tmp_path: Path) -> None:
    # D4RL's AntMaze layout: no next_observations, terminals on the goal steps while the ant walks on
    n = 12
    obs = np.arange(n * 3, dtype=np.float32).reshape(n, 3)
    terminals = np.zeros(n, bool)
    terminals[[3, 4]] = True
    timeouts = np.zeros(n, bool)
    timeouts[[7, 11]] = True
    path = tmp_path / "antmaze-medium-play-v2.hdf5"
    with h5py.File(path, "w") as f:
        for key, value in (("observations", obs), ("actions", np.zeros((n, 2), np.float32)),
                           ("rewards", terminals.astype(np.float32)), ("terminals", terminals),
                           ("timeouts", timeouts), ("infos/goal", np.zeros((n, 2))), ("infos/qpos", obs)):
            f[key] = value
    ds = load_hdf5(path)
    np.testing.assert_array_equal(ds.next_observations[:7], obs[1:8])
    np.testing.assert_array_equal(ds.next_observations[[7, 11]], obs[[7, 11]])  # successor not in the file
    np.testing.assert_array_equal(ds.episode_starts, [0, 8])  # the goal terminals did not end the first episode
    assert ds.terminals[[3, 4]].all() and "derived" in ds.metadata["next_observations"]


@pytest.mark.parametrize("key", FIELDS)
def test_missing_key_is_named(tmp_path: Path, key: str) -> None:
    # a file without infos/goal is not a maze file: its next observations cannot be read from the next row
    path = write_raw(tmp_path / "partial.hdf5", drop=key)
    with pytest.raises(PrefMoEError, match=f"partial.hdf5: missing D4RL key\\(s\\) {key}$"):
        load_hdf5(path)


def test_mismatched_lengths_name_file_and_field(tmp_path: Path) -> None:
    path = write_raw(tmp_path / "short.hdf5", override={"rewards": np.zeros(29, np.float32)})
    with pytest.raises(PrefMoEError, match=r"short\.hdf5: field 'rewards' has 29 rows, 'observations' has 30"):
        load_hdf5(path)


def test_mismatched_infos_length_is_named(tmp_path: Path) -> None:
    path = write_raw(tmp_path / "infos.hdf5")
    with h5py.File(path, "a") as f:
        f["infos/success"] = np.zeros(4)
    with pytest.raises(PrefMoEError, match=r"infos\.hdf5: field 'infos/success' has 4 rows"):
        load_hdf5(path)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_values_name_file_and_field(tmp_path: Path, bad: float) -> None:
    path = write_non_finite(tmp_path / "nan.hdf5", "next_observations", bad, row=12)
    with pytest.raises(PrefMoEError, match=r"nan\.hdf5: field 'next_observations' holds 1 non-finite values"):
        load_hdf5(path)


def test_a_group_where_a_field_belongs_is_reported(tmp_path: Path) -> None:
    path = write_raw(tmp_path / "group.hdf5", drop="rewards")
    with h5py.File(path, "a") as f:
        f.create_group("rewards")
    with pytest.raises(PrefMoEError, match=r"group\.hdf5: 'rewards' is a group"):
        load_hdf5(path)


def test_save_into_an_unwritable_place_raises(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(PrefMoEError, match="cannot write the dataset"):
        save_hdf5(make_dataset(), blocker / "sub" / "toy.hdf5")
