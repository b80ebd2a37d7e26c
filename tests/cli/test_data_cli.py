"""`prefmoe data list` and `prefmoe data info`, including bad input."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from prefmoe.cli.main import main
from prefmoe.data.hdf5 import save_hdf5
from prefmoe.data.locate import cache_path
from tests.conftest import SHARED_DATA, make_dataset, requires_shared_data
from tests.data.bad_files import write_non_finite, write_raw, write_truncated


def _info_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    assert main(["data", "info", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_info_json_on_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = save_hdf5(make_dataset(n_episodes=5, length=20), tmp_path / "toy.hdf5")
    s = _info_json(capsys, str(path))
    assert (s["n_transitions"], s["n_episodes"], s["obs_dim"], s["act_dim"]) == (100, 5, 5, 2)
    assert "return_mean" in s and "success_rate" in s


def test_info_counts_terminals_inside_episodes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ds = make_dataset(n_episodes=2, length=10, terminate_every=5)  # two timeouts
    ds.terminals[[3, 4]] = True  # the trajectory runs on past them (D4RL's AntMaze goal steps)
    path = save_hdf5(ds, tmp_path / "goal.hdf5")
    assert main(["data", "info", str(path)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("episode ends"))
    assert line.endswith("0.0% terminal, 2 timeouts; 2 terminal steps inside episodes (the trajectory runs on)")


def test_info_finds_a_task_in_prefmoe_data(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    save_hdf5(make_dataset(n_episodes=3, length=10), tmp_path / "data" / "hopper-medium-replay.hdf5")
    monkeypatch.setenv("PREFMOE_DATA", f"{tmp_path / 'empty'}:{tmp_path / 'data'}")
    s = _info_json(capsys, "hopper-medium-replay")
    assert s["n_transitions"] == 30
    assert s["task"] == "hopper-medium-replay"
    assert s["normalized_score_mean"] is not None


def test_info_finds_a_task_in_the_cache(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    ds = make_dataset(n_episodes=2, length=500)
    ds.infos["success"] = np.arange(1000) == 10
    monkeypatch.setenv("PREFMOE_CACHE", str(tmp_path / "cache"))
    save_hdf5(ds, cache_path(tmp_path / "cache", "button-press", "mw1", 0))
    s = _info_json(capsys, "button-press")
    assert s["task"] == "button-press"
    assert s["success_rate"] == 0.5


def test_info_with_dataset_option_scores_for_the_named_task(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    path = save_hdf5(make_dataset(), tmp_path / "anything.hdf5")
    s = _info_json(capsys, "walker2d-medium-replay", "--dataset", str(path))
    assert s["task"] == "walker2d-medium-replay"
    assert s["source"] == str(path)


def test_info_reads_a_minari_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from prefmoe.data.minari_format import save_minari

    folder = save_minari(make_dataset(n_episodes=2, length=4), tmp_path, "prefmoe/toy-v0")
    assert _info_json(capsys, str(folder))["n_transitions"] == 8


def test_info_table_is_human_readable(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ds = make_dataset(n_episodes=4, length=25)
    ds.metadata.update(recipe="toy recipe", evals=[[1, 2.0]])
    path = save_hdf5(ds, tmp_path / "hopper-medium.hdf5")
    assert main(["data", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "100 in 4 episodes" in out
    assert "normalized score" in out
    assert "toy recipe" in out
    assert ds.fingerprint() in out


@requires_shared_data
def test_info_reads_the_shared_hopper_medium_replay(capsys: pytest.CaptureFixture[str],
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PREFMOE_DATA", str(SHARED_DATA))
    s = _info_json(capsys, "hopper-medium-replay")
    assert (s["n_transitions"], s["n_episodes"]) == (170_000, 1_185)
    assert s["return_mean"] == pytest.approx(402, abs=1)
    assert s["normalized_score_mean"] == pytest.approx(13.0, abs=0.1)
    assert s["behaviour_algorithm"].startswith("SAC")


def test_console_script_exits_0_and_prints_json(tmp_path: Path) -> None:
    path = save_hdf5(make_dataset(n_episodes=2, length=5), tmp_path / "toy.hdf5")
    proc = subprocess.run([sys.executable, "-m", "prefmoe.cli.main", "data", "info", str(path), "--json"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["n_transitions"] == 10


def test_list_shows_data_folders_and_cache(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    save_hdf5(make_dataset(n_episodes=1, length=3), tmp_path / "data" / "door-open.hdf5")
    save_hdf5(make_dataset(n_episodes=1, length=3), cache_path(tmp_path / "cache", "sweep-into", "mw1", 2))
    monkeypatch.setenv("PREFMOE_DATA", str(tmp_path / "data"))
    monkeypatch.setenv("PREFMOE_CACHE", str(tmp_path / "cache"))
    assert main(["data", "list"]) == 0
    out = capsys.readouterr().out
    assert "door-open" in out and "PREFMOE_DATA[0]" in out
    assert "sweep-into" in out and "cache" in out
    assert main(["data", "list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {(r["task"], r["where"]) for r in rows} == {("door-open", "PREFMOE_DATA[0]"), ("sweep-into", "cache")}


def test_list_with_nothing_found_says_where_it_looked(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["data", "list"]) == 0
    assert "no datasets found" in capsys.readouterr().out


# ------------------------------------------------------------------------------------------------- bad input
def _corrupt(path: Path) -> Path:
    path.write_bytes(bytes(range(256)) * 20)
    return path


BAD_FILES = {
    "missing": (lambda p: p, "no such file"),
    "truncated": (lambda p: write_truncated(p, keep=1 / 3), "truncated|not a readable HDF5"),
    "corrupt": (_corrupt, "not a readable HDF5 file"),
    "missing_keys": (lambda p: write_raw(p, drop="timeouts"), r"missing D4RL key\(s\) timeouts"),
    "mismatched_lengths": (lambda p: write_raw(p, override={"actions": np.zeros((7, 2), np.float32)}),
                           "field 'actions' has 7 rows, 'observations' has 30"),
    "nan": (lambda p: write_non_finite(p, "rewards", np.nan), "field 'rewards' holds 1 non-finite values"),
    "inf": (lambda p: write_non_finite(p, "observations", np.inf), "field 'observations' holds 1 non-finite"),
}


@pytest.mark.parametrize("kind", list(BAD_FILES))
def test_bad_file_exits_2_with_one_line_naming_file_and_problem(
    kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    make, problem = BAD_FILES[kind]
    path = make(tmp_path / "BAD.hdf5")
    before = sorted(tmp_path.rglob("*"))
    assert main(["data", "info", str(path), "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("prefmoe: error: ")
    assert str(path) in lines[0]
    assert re.search(problem, lines[0]), lines[0]
    assert "Traceback" not in captured.err
    assert sorted(tmp_path.rglob("*")) == before


def test_unknown_task_exits_2_with_close_matches(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["data", "info", "hopper-medium-replai"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert "hopper-medium-replay" in err and "unknown task" in err


def test_task_with_no_file_exits_2_naming_the_places_searched(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PREFMOE_DATA", str(tmp_path / "nowhere"))
    assert main(["data", "info", "door-open"]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "nowhere") in err and "prefmoe data build door-open" in err


def test_info_without_a_name_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["data", "info"]) == 2
    assert "give a dataset PATH or a TASK" in capsys.readouterr().err


def test_info_reads_a_minari_dataset_by_id(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    from prefmoe.data.minari_format import save_minari

    save_minari(make_dataset(n_episodes=3, length=4), tmp_path, "prefmoe/toy-v0")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    assert _info_json(capsys, "minari:prefmoe/toy-v0")["n_episodes"] == 3
