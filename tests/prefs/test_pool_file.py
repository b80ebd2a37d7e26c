from __future__ import annotations

import json
import re

import numpy as np
import pytest
from safetensors.numpy import save_file

from prefmoe.errors import PrefMoEError
from prefmoe.prefs.pool import OPTIONAL_ARRAYS, PreferencePool
from prefmoe.prefs.pool_file import HEADER_KEY, read_header
from tests.conftest import make_dataset
from tests.prefs.pool_fixtures import make_pool


def test_save_load_round_trip_keeps_arrays_and_metadata(toy_dataset, tmp_path):
    pool = make_pool(toy_dataset, redundancy=2)
    pool.save(tmp_path / "p.pool")
    back = PreferencePool.load(tmp_path / "p.pool", toy_dataset)
    for name in ("start0", "start1", "label", *OPTIONAL_ARRAYS):
        np.testing.assert_array_equal(getattr(back, name), getattr(pool, name))
    assert back.segment_len == pool.segment_len
    assert back.metadata["crowd"] == {"preset": "test", "seed": 0}
    assert back.metadata["dataset_fingerprint"] == toy_dataset.fingerprint()
    assert back.source == str(tmp_path / "p.pool")


def test_missing_optional_arrays_stay_none(toy_dataset, tmp_path):
    pool = make_pool(toy_dataset, ground_truth=False)
    pool.query_order = None
    pool.save(tmp_path / "p.pool")
    back = PreferencePool.load(tmp_path / "p.pool")
    assert back.gt_label is None and back.p_second is None and back.query_order is None
    assert back.annotator is not None


def test_file_is_safetensors_with_a_json_header(toy_dataset, tmp_path):
    make_pool(toy_dataset).save(tmp_path / "p.pool")
    header = read_header(tmp_path / "p.pool")
    assert header["format_version"] == 1 and header["segment_len"] == 10
    assert header["metadata"]["env_id"] == "Toy-v0"


def test_same_pool_writes_identical_bytes(toy_dataset, tmp_path):
    make_pool(toy_dataset).save(tmp_path / "a.pool")
    make_pool(toy_dataset).save(tmp_path / "b.pool")
    assert (tmp_path / "a.pool").read_bytes() == (tmp_path / "b.pool").read_bytes()


def test_load_checks_the_dataset_fingerprint(toy_dataset, tmp_path):
    make_pool(toy_dataset).save(tmp_path / "p.pool")
    with pytest.raises(PrefMoEError, match="was built for dataset toy"):
        PreferencePool.load(tmp_path / "p.pool", make_dataset(seed=5))


def test_corrupt_pool_file_is_a_clear_error(toy_dataset, tmp_path):
    make_pool(toy_dataset).save(tmp_path / "p.pool")
    data = (tmp_path / "p.pool").read_bytes()
    (tmp_path / "p.pool").write_bytes(data[: len(data) // 2])
    with pytest.raises(PrefMoEError, match="p.pool: not a readable pool file"):
        PreferencePool.load(tmp_path / "p.pool")


def test_garbage_file_is_a_clear_error(tmp_path):
    (tmp_path / "p.pool").write_bytes(b"\x00garbage" * 10)
    with pytest.raises(PrefMoEError, match="not a readable pool file"):
        PreferencePool.load(tmp_path / "p.pool")


def test_safetensors_file_without_pool_header_is_refused(tmp_path):
    save_file({"x": np.zeros(3, np.float32)}, str(tmp_path / "w.safetensors"))
    with pytest.raises(PrefMoEError, match="not a prefmoe pool"):
        PreferencePool.load(tmp_path / "w.safetensors")


def test_newer_format_version_is_refused(tmp_path):
    header = {"format": "prefmoe-pool", "format_version": 99, "segment_len": 5, "n_labels": 1, "metadata": {}}
    arrays = {"start0": np.zeros(1, np.int64), "start1": np.ones(1, np.int64), "label": np.zeros(1, np.float32)}
    save_file(arrays, str(tmp_path / "p.pool"), metadata={HEADER_KEY: json.dumps(header)})
    with pytest.raises(PrefMoEError, match="format version 99"):
        PreferencePool.load(tmp_path / "p.pool")


def test_bad_labels_in_a_file_are_refused_on_load(tmp_path):
    header = {"format": "prefmoe-pool", "format_version": 1, "segment_len": 5, "n_labels": 1, "metadata": {}}
    arrays = {"start0": np.zeros(1, np.int64), "start1": np.ones(1, np.int64), "label": np.full(1, 3, np.float32)}
    save_file(arrays, str(tmp_path / "p.pool"), metadata={HEADER_KEY: json.dumps(header)})
    with pytest.raises(PrefMoEError, match="labels must be"):
        PreferencePool.load(tmp_path / "p.pool")


@pytest.mark.parametrize(("header", "problem"), [
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ('{"format": ' + "1" * 5000 + "}", "Exceeds the limit (4300 digits) for integer string conversion"),
])
def test_a_pool_header_nested_too_deeply_or_with_a_number_too_long_to_read_is_refused(tmp_path, header, problem):
    arrays = {"start0": np.zeros(1, np.int64), "start1": np.ones(1, np.int64), "label": np.zeros(1, np.float32)}
    save_file(arrays, str(tmp_path / "p.pool"), metadata={HEADER_KEY: header})
    with pytest.raises(PrefMoEError, match=rf"p\.pool: pool header is not valid JSON \({re.escape(problem)}"):
        PreferencePool.load(tmp_path / "p.pool")


def test_a_segment_start_near_the_largest_int64_is_refused_as_outside_the_dataset(toy_dataset, tmp_path):
    pool = make_pool(toy_dataset)
    start1 = pool.start1.copy()
    start1[3] = 2**63 - 1  # start + segment_len wraps around to a negative number
    header = {"format": "prefmoe-pool", "format_version": 1, "segment_len": pool.segment_len,
              "n_labels": pool.n_labels, "metadata": pool.metadata}
    arrays = {"start0": pool.start0, "start1": start1, "label": pool.label.astype(np.float32)}
    save_file(arrays, str(tmp_path / "p.pool"), metadata={HEADER_KEY: json.dumps(header)})
    with pytest.raises(PrefMoEError, match=r"p\.pool: segment 1 of label 3 starts at 9223372036854775807 with "
                                           r"length 10, outside the dataset's 240 transitions"):
        PreferencePool.load(tmp_path / "p.pool", toy_dataset)


def test_missing_pool_file_is_a_clear_error(tmp_path):
    with pytest.raises(PrefMoEError, match="no such pool file"):
        PreferencePool.load(tmp_path / "nope.pool")


def test_invalid_pool_is_not_written(toy_dataset, tmp_path):
    pool = make_pool(toy_dataset)
    pool.label[0] = 7
    with pytest.raises(PrefMoEError):
        pool.save(tmp_path / "p.pool")
    assert list(tmp_path.iterdir()) == []


def test_every_flipped_byte_of_a_pool_file_is_an_error_or_loads_the_same_pool(toy_dataset, tmp_path):
    pool = make_pool(toy_dataset)
    pool.save(tmp_path / "p.pool")
    original = (tmp_path / "p.pool").read_bytes()
    errors, tried = 0, range(0, len(original), 3)  # every third byte: header, padding and each array
    for i in tried:
        flipped = bytearray(original)
        flipped[i] ^= 0x10
        (tmp_path / "p.pool").write_bytes(bytes(flipped))
        try:
            back = PreferencePool.load(tmp_path / "p.pool")
        except PrefMoEError as exc:
            assert "\n" not in str(exc) and "p.pool" in str(exc)
            errors += 1
            continue
        for name in ("start0", "start1", "label", *OPTIONAL_ARRAYS):
            np.testing.assert_array_equal(getattr(back, name), getattr(pool, name), err_msg=f"byte {i}")
        assert back.segment_len == pool.segment_len and back.metadata == pool.metadata, f"byte {i}"
    assert errors > 0.9 * len(tried)


def test_a_flipped_label_byte_is_refused_as_not_matching_the_checksum(toy_dataset, tmp_path):
    make_pool(toy_dataset).save(tmp_path / "p.pool")
    data = bytearray((tmp_path / "p.pool").read_bytes())
    data[-3] ^= 0x01  # inside the last array's bytes: still a valid number
    (tmp_path / "p.pool").write_bytes(bytes(data))
    with pytest.raises(PrefMoEError, match=r"p.pool: corrupt file: its content does not match the checksum"):
        PreferencePool.load(tmp_path / "p.pool")


def test_a_pool_written_before_checksums_still_loads(toy_dataset, tmp_path):
    pool = make_pool(toy_dataset)
    header = {"format": "prefmoe-pool", "format_version": 1, "segment_len": pool.segment_len,
              "n_labels": pool.n_labels, "metadata": pool.metadata}
    arrays = {"start0": pool.start0, "start1": pool.start1, "label": pool.label.astype(np.float32)}
    save_file(arrays, str(tmp_path / "old.pool"), metadata={HEADER_KEY: json.dumps(header)})
    back = PreferencePool.load(tmp_path / "old.pool", toy_dataset)
    np.testing.assert_array_equal(back.label, pool.label)
