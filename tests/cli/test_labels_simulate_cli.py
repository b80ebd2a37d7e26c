from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from prefmoe.cli.main import main
from prefmoe.data.hdf5 import save_hdf5
from prefmoe.prefs.pool import PreferencePool
from tests.conftest import SHARED_DATA, requires_shared_data
from tests.prefs.toy_locomotion import make_locomotion_dataset

DONE_WHEN = ["--pairs", "500", "--segment-len", "50", "--annotators", "100", "--seed", "3"]


@pytest.fixture(scope="module")
def toy_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("data") / "toy-hopper.hdf5"
    save_hdf5(make_locomotion_dataset(n_episodes=40, length=120), path)
    return path


def _info(path: Path, capsys: pytest.CaptureFixture[str]) -> dict:
    capsys.readouterr()
    assert main(["labels", "info", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def _simulate(dataset: Path, out: Path, *extra: str) -> int:
    return main(["labels", "simulate", "--dataset", str(dataset), *DONE_WHEN, "--out", str(out), *extra])


def _check_done_when(dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], agreement: tuple) -> None:
    out = tmp_path / "p.pool"
    assert _simulate(dataset, out) == 0
    info = _info(out, capsys)
    assert info["n_pairs"] == 500 and info["n_labels"] == 500 and info["n_annotators"] == 100
    assert info["labels_per_annotator"]["min"] == info["labels_per_annotator"]["max"] == 5
    assert 0.02 <= info["tie_rate"] <= 0.15
    assert agreement[0] <= info["gt_agreement"] <= agreement[1]
    again = tmp_path / "again.pool"
    assert _simulate(dataset, again) == 0
    assert out.read_bytes() == again.read_bytes()


def test_simulate_then_info_reports_the_done_when_numbers(toy_file: Path, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    _check_done_when(toy_file, tmp_path, capsys, (0.6, 0.86))


def test_flip_rate_lowers_agreement_by_the_expected_amount(toy_file: Path, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    clean, flipped = tmp_path / "clean.pool", tmp_path / "flipped.pool"
    assert main(["labels", "simulate", "--dataset", str(toy_file), "--pairs", "3000", "--seed", "1",
                 "--out", str(clean)]) == 0
    assert main(["labels", "simulate", "--dataset", str(toy_file), "--pairs", "3000", "--seed", "1",
                 "--flip-rate", "0.2", "--out", str(flipped)]) == 0
    a, b = _info(clean, capsys)["gt_agreement"], _info(flipped, capsys)["gt_agreement"]
    assert b == pytest.approx(a - 0.2 * (2 * a - 1), abs=0.03)
    assert int(PreferencePool.load(flipped).corrupted.sum()) > 0


def test_redundant_crowd_with_dawid_skene_writes_one_label_per_pair(toy_file: Path, tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ds.pool"
    assert main(["labels", "simulate", "--dataset", str(toy_file), "--pairs", "200", "--annotators", "20",
                 "--redundancy", "3", "--aggregate", "dawid-skene", "--assignment", "by-content",
                 "--preset", "types", "--out", str(out)]) == 0
    pool = PreferencePool.load(out)
    assert pool.n_labels == 200 and pool.metadata["aggregation"]["method"] == "dawid-skene"
    assert pool.metadata["crowd"]["assignment"] == "by-content"


def test_smaller_crowd_labels_the_same_pairs_with_fewer_types(toy_file: Path, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    pools, types = {}, {}
    for n in (10, 100):
        out = tmp_path / f"n{n}.pool"
        assert main(["labels", "simulate", "--dataset", str(toy_file), "--pairs", "500", "--annotators", str(n),
                     "--seed", "3", "--out", str(out)]) == 0
        pools[n], types[n] = PreferencePool.load(out), _info(out, capsys)["n_types"]
    assert types[10] < types[100]
    np.testing.assert_array_equal(pools[10].start0, pools[100].start0)


@pytest.mark.parametrize("extra, message", [
    (["--redundancy", "200"], "redundancy"),
    (["--aggregate", "majority"], "--aggregate needs --redundancy"),
    (["--flip-rate", "1.5"], "--flip-rate"),
    (["--pairs", "0"], "--pairs"),
])
def test_bad_options_exit_2_with_one_line_and_write_nothing(toy_file: Path, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str], extra: list,
                                                            message: str) -> None:
    out = tmp_path / "bad.pool"
    capsys.readouterr()
    assert _simulate(toy_file, out, *extra) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_missing_dataset_exits_2_naming_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nope.hdf5"
    assert _simulate(missing, tmp_path / "p.pool") == 2
    assert "nope.hdf5" in capsys.readouterr().err


@requires_shared_data
def test_done_when_on_shared_hopper_medium_replay(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _check_done_when(SHARED_DATA / "hopper-medium-replay.hdf5", tmp_path, capsys, (0.65, 0.8))


def test_subsample_relabels_the_same_pairs_by_the_first_annotators(toy_file: Path, tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    full, sub = tmp_path / "full.pool", tmp_path / "sub.pool"
    assert main(["labels", "simulate", "--dataset", str(toy_file), "--pairs", "300", "--out", str(full)]) == 0
    assert main(["labels", "subsample", str(full), "--dataset", str(toy_file), "--annotators", "10",
                 "--out", str(sub)]) == 0
    a, b = PreferencePool.load(full), PreferencePool.load(sub)
    assert set(np.unique(b.annotator)) == set(range(10))
    np.testing.assert_array_equal(np.sort(a.start0 * 10**6 + a.start1), np.sort(b.start0 * 10**6 + b.start1))
    assert _info(sub, capsys)["n_types"] <= _info(full, capsys)["n_types"]


def test_subsample_of_a_pool_that_was_not_simulated_exits_2(toy_file: Path, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    plain = tmp_path / "plain.pool"
    PreferencePool(start0=np.array([0]), start1=np.array([200]), label=np.array([1.0], np.float32),
                   segment_len=10, metadata={}).save(plain)
    capsys.readouterr()
    assert main(["labels", "subsample", str(plain), "--dataset", str(toy_file), "--annotators", "5",
                 "--out", str(tmp_path / "o.pool")]) == 2
    assert "not a simulated pool" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["simulate", "subsample"])
def test_help_lists_the_options(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["labels", command, "--help"])
    assert exc.value.code == 0
    assert "--annotators" in capsys.readouterr().out
