"""The readout report: IQL score and fidelity per readout, paired against `last` over matched seeds."""

from __future__ import annotations

import json

import pytest

from prefmoe.experiments.readouts import readout_rows
from prefmoe.experiments.report import load_sweep, write_report
from tests.experiments.report_fixtures import write_headroom_sweep, write_readout_sweep


def test_each_readout_is_paired_with_last_over_the_same_seeds(tmp_path):
    rows = {(r.model, r.readout): r for r in readout_rows(load_sweep(write_readout_sweep(tmp_path)))}
    window = rows[("prefmoe", "window")]
    assert window.diff == pytest.approx(31.0) and window.matched == 3  # (30, 31, 32) over seeds 0-2
    assert window.diff_ci[0] == pytest.approx(30.0, abs=0.01) and window.diff_ci[1] == pytest.approx(32.0, abs=0.01)
    assert window.fidelity["spearman_step"] == pytest.approx(0.8)
    assert rows[("prefmoe", "last")].diff is None and rows[("prefmoe", "last")].score.mean == pytest.approx(40.0)
    assert rows[("mr", "-")].score.seeds == 3 and rows[("mr", "-")].diff is None  # one reward per transition


def test_a_sweep_that_does_not_vary_the_readout_has_no_readout_section(tmp_path):
    assert readout_rows(load_sweep(write_headroom_sweep(tmp_path))) == []
    assert "## Readouts" not in write_report(tmp_path, tmp_path / "r", plots=False)["report.md"].read_text()


def test_the_report_of_a_readout_sweep_has_the_readout_table(tmp_path):
    md = write_report(write_readout_sweep(tmp_path / "s"), tmp_path / "r", plots=False)["report.md"].read_text()
    assert "## Readouts" in md and "| button-press | prefmoe | window | 3 | 71.0" in md and "+31.0 (3)" in md


def test_the_readout_varies_when_the_last_records_leave_the_field_out_as_the_pipeline_writes_them(tmp_path):
    root = write_readout_sweep(tmp_path)
    for path in (root / "results").glob("*.json"):
        record = json.loads(path.read_text())
        if record["config"].get("readout") == "last":  # a later field at its default is not written
            del record["config"]["readout"]
            path.write_text(json.dumps(record))
    rows = {(r.model, r.readout): r for r in readout_rows(load_sweep(root))}
    assert rows[("prefmoe", "window")].diff == pytest.approx(31.0) and rows[("prefmoe", "last")].score.seeds == 3


def test_columns_name_the_readout_a_cell_used_and_leave_it_out_where_it_means_nothing(tmp_path):
    root = write_readout_sweep(tmp_path)
    for path in (root / "results").glob("*.json"):
        record = json.loads(path.read_text())
        if record["config"].get("readout") == "last" or record["config"]["model"] == "mr":
            record["config"].pop("readout", None)  # as the pipeline writes them: a later field at its default
            path.write_text(json.dumps(record))
    columns = set(load_sweep(root).columns())
    assert {"prefmoe readout=last", "prefmoe readout=window", "mr"} <= columns  # not `readout=default`
    assert not any("default" in c for c in columns)
