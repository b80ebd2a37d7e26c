"""Finding data: explicit paths, the search path, the versioned build cache."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from prefmoe import __version__
from prefmoe.data.hdf5 import save_hdf5
from prefmoe.data.locate import DataLocator, cache_path, load_dataset, parse_cache_name
from prefmoe.data.minari_format import save_minari
from prefmoe.errors import PrefMoEError
from tests.conftest import make_dataset


def _touch(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"")
    return path


def test_cache_path_is_keyed_by_task_recipe_seed_and_version(tmp_path: Path) -> None:
    path = cache_path(tmp_path, "button-press", "mw1", 3)
    assert path == tmp_path / "datasets" / f"button-press--mw1--seed3--v{__version__}.hdf5"
    assert cache_path(tmp_path, "button-press", "mw2", 3) != path
    assert cache_path(tmp_path, "button-press", "mw1", 4) != path


def test_parse_cache_name_inverts_cache_path(tmp_path: Path) -> None:
    assert parse_cache_name(cache_path(tmp_path, "hopper-medium", "sac-d4rl", 0).name) == (
        "hopper-medium", "sac-d4rl", 0, __version__)
    assert parse_cache_name("hopper-medium-replay.hdf5") is None
    assert parse_cache_name("a--b--seedX--v1.hdf5") is None


def test_from_env_reads_colon_separated_folders_and_cache() -> None:
    loc = DataLocator.from_env({"PREFMOE_DATA": "/a:/b::/c", "PREFMOE_CACHE": "/cache"})
    assert loc.search_path == (Path("/a"), Path("/b"), Path("/c"))
    assert loc.cache_dir == Path("/cache")


def test_from_env_defaults_to_the_user_cache() -> None:
    loc = DataLocator.from_env({})
    assert loc.search_path == ()
    assert loc.cache_dir == Path("~/.cache/prefmoe").expanduser()


def test_explicit_path_wins(tmp_path: Path) -> None:
    f = _touch(tmp_path / "mine.hdf5")
    _touch(tmp_path / "data" / "hopper-medium.hdf5")
    loc = DataLocator(search_path=(tmp_path / "data",), cache_dir=tmp_path / "cache")
    assert loc.resolve(str(f)) == f


def test_missing_explicit_path_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(PrefMoEError, match=r"absent\.hdf5: no such file"):
        DataLocator().resolve(tmp_path / "absent.hdf5")


def test_task_found_in_the_first_folder_holding_it(tmp_path: Path) -> None:
    _touch(tmp_path / "b" / "hopper-medium-replay.hdf5")
    _touch(tmp_path / "c" / "hopper-medium-replay.hdf5")
    loc = DataLocator(search_path=(tmp_path / "a", tmp_path / "b", tmp_path / "c"), cache_dir=tmp_path / "cache")
    assert loc.resolve("hopper-medium-replay") == tmp_path / "b" / "hopper-medium-replay.hdf5"


def test_task_found_under_its_alias_file_name(tmp_path: Path) -> None:
    f = _touch(tmp_path / "d4rl" / "hopper-medium-replay-v2.hdf5")
    loc = DataLocator(search_path=(tmp_path / "d4rl",), cache_dir=tmp_path / "cache")
    assert loc.resolve("hopper-medium-replay") == f
    assert loc.resolve("hopper-medium-replay-v2") == f


def test_search_path_comes_before_the_cache(tmp_path: Path) -> None:
    _touch(cache_path(tmp_path / "cache", "door-open", "mw1", 0))
    f = _touch(tmp_path / "data" / "door-open.hdf5")
    loc = DataLocator(search_path=(tmp_path / "data",), cache_dir=tmp_path / "cache")
    assert loc.resolve("door-open") == f


def test_cache_is_used_when_the_folders_lack_the_task(tmp_path: Path) -> None:
    built = _touch(cache_path(tmp_path / "cache", "door-open", "mw1", 0))
    loc = DataLocator(search_path=(tmp_path / "data",), cache_dir=tmp_path / "cache")
    assert loc.resolve("door-open") == built
    assert loc.resolve("door-open", recipe_id="mw1", seed=0) == built


def test_cache_never_returns_a_file_of_another_recipe_or_version(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    _touch(cache / "datasets" / "door-open--mw1--seed0--v0.0.0-old.hdf5")
    _touch(cache_path(cache, "door-open", "mw0", 0))
    loc = DataLocator(cache_dir=cache)
    with pytest.raises(PrefMoEError, match="no dataset for task door-open"):
        loc.resolve("door-open", recipe_id="mw1", seed=0)
    with pytest.raises(PrefMoEError, match="no dataset for task door-open"):
        loc.resolve("door-open", recipe_id="mw1")
    assert loc.resolve("door-open") == cache_path(cache, "door-open", "mw0", 0)


def test_cache_prefers_the_newest_build(tmp_path: Path) -> None:
    old = _touch(cache_path(tmp_path, "door-open", "mw1", 0))
    new = _touch(cache_path(tmp_path, "door-open", "mw1", 1))
    past = time.time() - 100
    os.utime(old, (past, past))
    assert DataLocator(cache_dir=tmp_path).resolve("door-open") == new


def test_not_found_lists_where_it_looked(tmp_path: Path) -> None:
    loc = DataLocator(search_path=(tmp_path / "x", tmp_path / "y"), cache_dir=tmp_path / "cache")
    with pytest.raises(PrefMoEError) as info:
        loc.resolve("button-press")
    msg = str(info.value)
    assert str(tmp_path / "x") in msg and str(tmp_path / "y") in msg and str(tmp_path / "cache" / "datasets") in msg
    assert "prefmoe data build button-press" in msg
    assert "\n" not in msg


def test_not_found_for_a_task_that_is_not_built_says_how_to_build_it(tmp_path: Path) -> None:
    with pytest.raises(PrefMoEError, match="build it with `prefmoe data build antmaze-large-play`"):
        DataLocator(cache_dir=tmp_path).resolve("antmaze-large-play")


def test_unknown_name_suggests_close_tasks(tmp_path: Path) -> None:
    with pytest.raises(PrefMoEError, match="'hoper-medium' is neither a file nor a known task.*hopper-medium"):
        DataLocator(cache_dir=tmp_path).resolve("hoper-medium")


def test_list_shows_folders_and_cache_with_stale_builds(tmp_path: Path) -> None:
    a = _touch(tmp_path / "a" / "hopper-medium-replay.hdf5")
    other = _touch(tmp_path / "a" / "notes.hdf5")
    _touch(tmp_path / "a" / "README.md")
    built = _touch(cache_path(tmp_path / "cache", "button-press", "mw1", 0))
    stale = _touch(tmp_path / "cache" / "datasets" / "button-press--mw1--seed0--v0.0.1.hdf5")
    loc = DataLocator(search_path=(tmp_path / "missing", tmp_path / "a"), cache_dir=tmp_path / "cache")
    rows = loc.list()
    assert (("hopper-medium-replay", a, "PREFMOE_DATA[1]") in rows and (None, other, "PREFMOE_DATA[1]") in rows)
    assert ("button-press", built, "cache") in rows
    assert ("button-press", stale, "cache (stale: v0.0.1)") in rows
    assert len(rows) == 4


def test_list_shows_minari_datasets_in_data_folders(tmp_path: Path) -> None:
    folder = save_minari(make_dataset(n_episodes=2, length=3), tmp_path / "m", "prefmoe/door-open-v0")
    rows = DataLocator(search_path=(tmp_path / "m",), cache_dir=tmp_path / "cache").list()
    assert rows == [(None, folder, "PREFMOE_DATA[0] (minari)")]


def test_load_dataset_opens_hdf5_and_minari(tmp_path: Path) -> None:
    ds = make_dataset(n_episodes=2, length=3)
    h5 = save_hdf5(ds, tmp_path / "toy.hdf5")
    folder = save_minari(ds, tmp_path / "m", "prefmoe/toy-v0")
    assert load_dataset(h5).fingerprint() == ds.fingerprint()
    assert load_dataset(folder).fingerprint() == ds.fingerprint()
    with pytest.raises(PrefMoEError, match="a folder, but not a Minari dataset"):
        load_dataset(tmp_path)


def test_minari_names_resolve_under_the_minari_root(tmp_path: Path) -> None:
    folder = save_minari(make_dataset(n_episodes=2, length=3), tmp_path / "minari", "prefmoe/toy-v0")
    loc = DataLocator.from_env({"MINARI_DATASETS_PATH": str(tmp_path / "minari"), "PREFMOE_CACHE": str(tmp_path)})
    assert loc.resolve("minari:prefmoe/toy-v0") == folder
    assert (None, folder, "MINARI_DATASETS_PATH (minari:prefmoe/toy-v0)") in loc.list()
    with pytest.raises(PrefMoEError, match=r"no Minari dataset 'prefmoe/other-v0' .*found: prefmoe/toy-v0"):
        loc.resolve("minari:prefmoe/other-v0")


def test_minari_name_without_a_root_is_an_error() -> None:
    with pytest.raises(PrefMoEError, match="set MINARI_DATASETS_PATH"):
        DataLocator().resolve("minari:prefmoe/toy-v0")


def test_default_cache_is_the_expanded_user_cache() -> None:
    assert DataLocator().cache_dir == Path("~/.cache/prefmoe").expanduser()
