"""`prefmoe report DIR`: writes the report folder; a folder that is not a sweep exits 2 with one line."""

from __future__ import annotations

from prefmoe.cli.main import main
from tests.experiments.report_fixtures import write_table_sweep


def test_report_command_writes_report_md_and_tables(tmp_path, capsys):
    write_table_sweep(tmp_path / "sw")
    assert main(["report", str(tmp_path / "sw"), "--no-plots"]) == 0
    assert (tmp_path / "sw" / "report" / "report.md").exists()
    assert (tmp_path / "sw" / "report" / "table.tex").exists()
    assert "report.md" in capsys.readouterr().out


def test_report_on_a_folder_that_is_not_a_sweep_exits_2_with_one_line(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a sweep folder" in err[0]
