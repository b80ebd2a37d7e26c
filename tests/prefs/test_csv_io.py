from __future__ import annotations

import numpy as np
import pytest

from prefmoe.errors import PrefMoEError
from prefmoe.prefs.csv_io import export_csv, import_csv
from prefmoe.prefs.pool import OPTIONAL_ARRAYS
from tests.prefs.pool_fixtures import make_pool


def test_csv_round_trip_keeps_every_column(toy_dataset, tmp_path):
    pool = make_pool(toy_dataset, redundancy=2)
    export_csv(pool, tmp_path / "p.csv")
    back = import_csv(tmp_path / "p.csv", toy_dataset)
    for name in ("start0", "start1", "label", *OPTIONAL_ARRAYS):
        np.testing.assert_array_equal(getattr(back, name), getattr(pool, name))
    assert back.segment_len == pool.segment_len
    assert back.metadata["dataset_fingerprint"] == toy_dataset.fingerprint()


def test_csv_header_names_the_documented_columns(toy_dataset, tmp_path):
    export_csv(make_pool(toy_dataset, ground_truth=False), tmp_path / "p.csv")
    header = (tmp_path / "p.csv").read_text().splitlines()[0]
    assert header == "pair_id,start0,start1,segment_len,label,annotator,query_order"


def test_hand_written_csv_with_minimal_columns(toy_dataset, tmp_path):
    (tmp_path / "h.csv").write_text("start0,start1,label\n0,45,1\n50,130,0.5\n")
    pool = import_csv(tmp_path / "h.csv", toy_dataset, segment_len=10)
    np.testing.assert_array_equal(pool.label, [1, 0.5])
    assert pool.annotator is None and pool.gt_label is None


def test_csv_label_outside_the_set_is_refused(toy_dataset, tmp_path):
    (tmp_path / "h.csv").write_text("start0,start1,label\n0,45,2\n")
    with pytest.raises(PrefMoEError, match="labels must be 0"):
        import_csv(tmp_path / "h.csv", toy_dataset, segment_len=10)


def test_csv_non_number_names_the_line(toy_dataset, tmp_path):
    (tmp_path / "h.csv").write_text("start0,start1,label\n0,45,1\n0,x,1\n")
    with pytest.raises(PrefMoEError, match="h.csv: line 3: column start1 is 'x'"):
        import_csv(tmp_path / "h.csv", toy_dataset, segment_len=10)


def test_csv_segment_crossing_an_episode_is_refused(toy_dataset, tmp_path):
    (tmp_path / "h.csv").write_text("start0,start1,label\n35,45,1\n")
    with pytest.raises(PrefMoEError, match="crosses the end of episode 0"):
        import_csv(tmp_path / "h.csv", toy_dataset, segment_len=10)


def test_csv_without_length_needs_the_option(toy_dataset, tmp_path):
    (tmp_path / "h.csv").write_text("start0,start1,label\n0,45,1\n")
    with pytest.raises(PrefMoEError, match="no segment_len column"):
        import_csv(tmp_path / "h.csv", toy_dataset)


def test_csv_length_disagreeing_with_option_is_refused(toy_dataset, tmp_path):
    (tmp_path / "h.csv").write_text("start0,start1,segment_len,label\n0,45,10,1\n")
    with pytest.raises(PrefMoEError, match="segment_len is 10, but 20 was given"):
        import_csv(tmp_path / "h.csv", toy_dataset, segment_len=20)


def test_csv_missing_column_is_named(toy_dataset, tmp_path):
    (tmp_path / "h.csv").write_text("start0,label\n0,1\n")
    with pytest.raises(PrefMoEError, match="missing column.*start1"):
        import_csv(tmp_path / "h.csv", toy_dataset, segment_len=10)


def test_a_byte_order_mark_does_not_hide_the_first_column(toy_dataset, tmp_path):
    pool = make_pool(toy_dataset, redundancy=2)
    export_csv(pool, tmp_path / "p.csv")
    (tmp_path / "bom.csv").write_bytes(b"\xef\xbb\xbf" + (tmp_path / "p.csv").read_bytes())
    back = import_csv(tmp_path / "bom.csv", toy_dataset)
    np.testing.assert_array_equal(back.pair_id, pool.pair_id)


def test_spaces_around_column_names_are_ignored(toy_dataset, tmp_path):
    (tmp_path / "h.csv").write_text(" start0 , start1,label \n0,45,1\n")
    assert import_csv(tmp_path / "h.csv", toy_dataset, segment_len=10).n_labels == 1


@pytest.mark.parametrize(("text", "error"), [
    ("start0,start_1,label\n0,45,1\n", r"h.csv: missing column\(s\) start1"),
    ("start0,start1,label,label\n0,45,1,0\n", r"h.csv: column\(s\) 'label' appear more than once"),
    ("start0,start1,label\n0,45,1\n50,130,0.5,7\n", r"h.csv: line 3 has 4 cells, the header names 3 columns"),
], ids=["a header without a needed column", "a repeated column", "a row with more filled cells than columns"])
def test_a_malformed_table_is_refused(toy_dataset, tmp_path, text, error):
    (tmp_path / "h.csv").write_text(text)
    with pytest.raises(PrefMoEError, match=error):
        import_csv(tmp_path / "h.csv", toy_dataset, segment_len=10)


def test_blank_lines_and_trailing_empty_cells_are_still_accepted(toy_dataset, tmp_path):
    (tmp_path / "h.csv").write_text("start0,start1,label\n0,45,1,\n\n50,130,0.5\n\n")
    np.testing.assert_array_equal(import_csv(tmp_path / "h.csv", toy_dataset, segment_len=10).label, [1, 0.5])


@pytest.mark.parametrize(("column", "text", "error"), [
    ("start1", "inf", "column start1 is 'inf', not a finite number"),
    ("annotator", "nan", "column annotator is 'nan', not an integer"),
    ("segment_len", "-inf", "column segment_len is '-inf', not a finite number"),
    ("annotator", "99999999999999999999", "column annotator is '99999999999999999999', not an integer"),
    ("p_second", "1e999", "column p_second is '1e999', not a finite number"),
])
def test_a_cell_a_float_cannot_hold_as_its_columns_number_is_one_error_naming_the_line(toy_dataset, tmp_path,
                                                                                     column, text, error):
    # These crashed with OverflowError / ValueError, or wrapped silently to another integer (found by fuzzing).
    cells = {"start0": "0", "start1": "45", "label": "1", "segment_len": "10", "annotator": "3", "p_second": "0.5"}
    cells[column] = text
    (tmp_path / "h.csv").write_text(",".join(cells) + "\n" + ",".join(cells.values()) + "\n")
    with pytest.raises(PrefMoEError, match=f"h.csv: line 2: {error}$"):
        import_csv(tmp_path / "h.csv", toy_dataset)
