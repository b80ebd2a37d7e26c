"""`prefmoe data build`: the done-when command, the cache default, and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from prefmoe.cli.main import main
from prefmoe.data.hdf5 import load_hdf5


@pytest.fixture(scope="module")
def built_twice(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, list[int]]:
    root = tmp_path_factory.mktemp("mw")
    codes = [main(["data", "build", "button-press", "--episodes", "4", "--out", str(root / f"{n}.hdf5"),
                   "--no-progress"]) for n in ("X", "Y")]
    return root / "X.hdf5", root / "Y.hdf5", codes


def test_build_button_press_writes_2000_transitions_with_successes_and_failures(built_twice) -> None:
    x, _, codes = built_twice
    assert codes == [0, 0]
    ds = load_hdf5(x)
    assert ds.n_transitions == 2000
    success = {bool(ds.infos["success"][ds.episode_slice(i)].max() > 0) for i in range(ds.n_episodes)}
    assert success == {True, False}


def test_same_command_twice_gives_identical_arrays(built_twice) -> None:
    x, y, _ = built_twice
    a, b = load_hdf5(x), load_hdf5(y)
    for name in ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    for key in a.infos:
        np.testing.assert_array_equal(a.infos[key], b.infos[key])


def test_info_reports_the_built_file(built_twice, capsys: pytest.CaptureFixture[str]) -> None:
    x, _, _ = built_twice
    assert main(["data", "info", str(x), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["n_transitions"] == 2000 and 0.0 < info["success_rate"] < 1.0


def test_build_without_out_writes_the_cache_and_then_reuses_it(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PREFMOE_CACHE", str(tmp_path / "c"))
    assert main(["data", "build", "window-close", "--episodes", "1", "--seed", "5", "--no-progress"]) == 0
    files = list((tmp_path / "c").rglob("*.hdf5"))
    assert len(files) == 1 and "window-close" in files[0].name and "seed5" in files[0].name
    capsys.readouterr()
    assert main(["data", "build", "window-close", "--episodes", "1", "--seed", "5", "--no-progress"]) == 0
    assert "already built" in capsys.readouterr().out


def test_locomotion_build_through_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "mr.hdf5"
    code = main(["data", "build", "hopper-medium-replay", "--out", str(out), "--total-steps", "200",
                 "--random-steps", "200", "--eval-every", "200", "--eval-episodes", "1", "--hidden", "8",
                 "--medium-threshold=-1e9", "--no-progress"])
    assert code == 0
    assert load_hdf5(out).n_transitions == 200
    assert "200 transitions" in capsys.readouterr().out


def _error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    return err


def test_unknown_task_exits_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _error(capsys, ["data", "build", "button-pres", "--out", str(tmp_path / "x.hdf5")])
    assert "unknown task" in err and "button-press" in err
    assert not list(tmp_path.iterdir())


def test_antmaze_refuses_the_metaworld_episode_count(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _error(capsys, ["data", "build", "antmaze-medium-play", "--episodes", "3", "--out", str(tmp_path / "x.hdf5")])
    assert "--episodes" in err and not (tmp_path / "x.hdf5").exists()


def test_options_of_the_other_domain_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _error(capsys, ["data", "build", "hopper-medium", "--episodes", "3", "--out", str(tmp_path / "x.hdf5")])
    assert "--episodes" in err


def test_bad_sizes_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert "episodes" in _error(capsys, ["data", "build", "button-press", "--episodes", "0", "--out",
                                         str(tmp_path / "x.hdf5")])
    assert "--hidden" in _error(capsys, ["data", "build", "hopper-medium", "--hidden", "a,b", "--out",
                                         str(tmp_path / "x.hdf5")])
    assert not list(tmp_path.iterdir())
