from __future__ import annotations

import json

import numpy as np
import pytest

from prefmoe.cli.main import main
from prefmoe.data.hdf5 import save_hdf5
from prefmoe.prefs.pool import PreferencePool
from tests.conftest import make_dataset
from tests.prefs.pool_fixtures import make_pool
from tests.prefs.unirlhf_files import write_unirlhf


@pytest.fixture
def toy_file(tmp_path):
    ds = make_dataset()
    path = save_hdf5(ds, tmp_path / "toy.hdf5")
    return path


@pytest.fixture
def pool_file(toy_file, tmp_path):
    from prefmoe.data.hdf5 import load_hdf5

    path = tmp_path / "p.pool"
    make_pool(load_hdf5(toy_file), n_pairs=200, redundancy=2).save(path)
    return path


def test_import_unirlhf_writes_a_pool(toy_file, tmp_path, capsys):
    from prefmoe.data.hdf5 import load_hdf5

    write_unirlhf(tmp_path / "u", load_hdf5(toy_file))
    out = tmp_path / "u.pool"
    assert main(["labels", "import-unirlhf", str(tmp_path / "u"), "--dataset", str(toy_file), "--out", str(out)]) == 0
    assert "30 labels, segment length 8, with scripted-teacher labels" in capsys.readouterr().out
    pool = PreferencePool.load(out, load_hdf5(toy_file))
    assert pool.n_labels == 30 and pool.has_ground_truth


def test_import_unirlhf_refuses_a_malicious_pickle_with_exit_2(toy_file, tmp_path, capsys):
    import os
    import pickle

    from prefmoe.data.hdf5 import load_hdf5

    write_unirlhf(tmp_path / "u", load_hdf5(toy_file), teacher=False)
    marker = tmp_path / "pwned"

    class Exploit:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    next((tmp_path / "u").glob("indices_1_*.pkl")).write_bytes(pickle.dumps(Exploit()))
    out = tmp_path / "u.pool"
    assert main(["labels", "import-unirlhf", str(tmp_path / "u"), "--dataset", str(toy_file), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "refused to unpickle GLOBAL" in err and "Traceback" not in err
    assert not marker.exists() and not out.exists()


def test_info_json_reports_the_required_keys(pool_file, capsys):
    assert main(["labels", "info", str(pool_file), "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["n_pairs"] == 200 and stats["n_labels"] == 400 and stats["n_annotators"] == 6
    for key in ("tie_rate", "position_bias", "gt_agreement", "bayes_ceiling", "fleiss_kappa",
                "within_type_agreement", "between_type_agreement", "gt_agreement_per_annotator"):
        assert key in stats


def test_info_prints_a_table(pool_file, capsys):
    assert main(["labels", "info", str(pool_file)]) == 0
    out = capsys.readouterr().out
    assert "n_pairs" in out and "200" in out


def test_info_against_another_dataset_fails_cleanly(pool_file, tmp_path, capsys):
    other = save_hdf5(make_dataset(seed=9), tmp_path / "other.hdf5")
    assert main(["labels", "info", str(pool_file), "--dataset", str(other)]) == 2
    assert "was built for dataset" in capsys.readouterr().err


def test_info_on_a_corrupt_pool_fails_cleanly(tmp_path, capsys):
    (tmp_path / "bad.pool").write_bytes(b"not a pool")
    assert main(["labels", "info", str(tmp_path / "bad.pool")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("prefmoe: error:") and "bad.pool" in err and len(err.strip().splitlines()) == 1


def test_flip_writes_a_corrupted_pool(pool_file, tmp_path, capsys):
    out = tmp_path / "f.pool"
    assert main(["labels", "flip", str(pool_file), "--rate", "0.2", "--seed", "0", "--out", str(out)]) == 0
    orig, flipped = PreferencePool.load(pool_file), PreferencePool.load(out)
    changed = orig.label != flipped.label
    assert changed.sum() == round(0.2 * orig.non_tie_mask().sum())
    np.testing.assert_array_equal(flipped.corrupted, changed)
    assert "flipped" in capsys.readouterr().out


def test_flip_with_bad_rate_writes_nothing(pool_file, tmp_path, capsys):
    out = tmp_path / "f.pool"
    assert main(["labels", "flip", str(pool_file), "--rate", "2", "--out", str(out)]) == 2
    assert "flip rate" in capsys.readouterr().err and not out.exists()


def test_csv_export_then_import_round_trips(pool_file, toy_file, tmp_path):
    csv_path, back = tmp_path / "p.csv", tmp_path / "back.pool"
    assert main(["labels", "export-csv", str(pool_file), "--out", str(csv_path)]) == 0
    assert main(["labels", "import-csv", str(csv_path), "--dataset", str(toy_file), "--out", str(back)]) == 0
    a, b = PreferencePool.load(pool_file), PreferencePool.load(back)
    np.testing.assert_array_equal(a.label, b.label)
    np.testing.assert_array_equal(a.annotator, b.annotator)


def test_import_csv_with_bad_rows_fails_cleanly(toy_file, tmp_path, capsys):
    (tmp_path / "h.csv").write_text("start0,start1,label\n0,300,1\n")
    out = tmp_path / "h.pool"
    assert main(["labels", "import-csv", str(tmp_path / "h.csv"), "--dataset", str(toy_file), "--segment-len", "10",
                 "--out", str(out)]) == 2
    assert "outside the dataset" in capsys.readouterr().err and not out.exists()


def test_missing_dataset_fails_cleanly(tmp_path, capsys):
    (tmp_path / "h.csv").write_text("start0,start1,label\n0,30,1\n")
    assert main(["labels", "import-csv", str(tmp_path / "h.csv"), "--dataset", str(tmp_path / "no.hdf5"),
                 "--out", str(tmp_path / "x.pool")]) == 2
    assert "no such file" in capsys.readouterr().err


def _one_line_error(capsys, code: int, needle: str) -> None:
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("prefmoe: error:") and err.count("\n") == 1 and needle in err, err
    assert "Traceback" not in err


def _write_unchecked_pool(path, start0, segment_len, n_transitions):
    """A pool file as an older prefmoe (or another tool) could write it: no checksum, not validated."""
    from safetensors.numpy import save_file

    from prefmoe.prefs.pool_file import HEADER_KEY

    n = len(start0)
    header = {"format": "prefmoe-pool", "format_version": 1, "segment_len": segment_len, "n_labels": n,
              "metadata": {"dataset_transitions": n_transitions}}
    arrays = {"start0": np.asarray(start0, np.int64), "start1": np.zeros(n, np.int64),
              "label": np.ones(n, np.float32)}
    save_file(arrays, str(path), metadata={HEADER_KEY: json.dumps(header)})


@pytest.mark.parametrize(("start0", "segment_len", "needle"), [
    ([0, -4], 10, "start0 of label 1 is -4"),
    ([0, 500], 10, "start0 of label 1 is 500, so its 10-step segment ends past the 240 transitions"),
    ([0, 1], 10**7, "segment_len must be an integer from 1 to 10000"),
])
@pytest.mark.parametrize("command", ["info", "flip"])
def test_info_and_flip_refuse_a_pool_that_cannot_index_its_dataset(tmp_path, capsys, start0, segment_len, needle,
                                                                   command):
    _write_unchecked_pool(tmp_path / "bad.pool", start0, segment_len, 240)
    extra = ["--rate", "0.5", "--out", str(tmp_path / "out.pool")] if command == "flip" else []
    _one_line_error(capsys, main(["labels", command, str(tmp_path / "bad.pool"), *extra]), needle)
    assert not (tmp_path / "out.pool").exists()


def test_flip_out_naming_a_folder_is_one_line(pool_file, tmp_path, capsys):
    (tmp_path / "adir").mkdir()
    code = main(["labels", "flip", str(pool_file), "--rate", "0.1", "--out", str(tmp_path / "adir")])
    _one_line_error(capsys, code, "adir: is a folder; give the name of a file to write")


def test_a_pool_with_a_flipped_byte_is_refused(pool_file, capsys):
    data = bytearray(pool_file.read_bytes())
    data[-5] ^= 0x04
    pool_file.write_bytes(bytes(data))
    _one_line_error(capsys, main(["labels", "info", str(pool_file)]), "does not match the checksum")


def test_import_unirlhf_refuses_labels_for_another_environment_unless_allowed(toy_file, tmp_path, capsys):
    from prefmoe.data.hdf5 import load_hdf5

    folder = tmp_path / "walker2d-medium-replay-v2"
    write_unirlhf(folder, load_hdf5(toy_file), teacher=False)
    args = ["labels", "import-unirlhf", str(folder), "--dataset", str(toy_file), "--out", str(tmp_path / "u.pool")]
    _one_line_error(capsys, main(args), "labels for walker2d-medium-replay")
    assert main([*args, "--allow-env-mismatch"]) == 0
    assert (tmp_path / "u.pool").exists()
