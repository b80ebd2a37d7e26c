"""A run folder: one same-run check (identity, ignore list, earlier configs read with the defaults), metrics.csv
appended row by row and cut back to a checkpoint on resume."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from prefmoe.errors import PrefMoEError
from prefmoe.run_folder import RunFolder, setting_changes


class _Kind(RunFolder):
    identity = ("config", "data")
    ignore = frozenset({"config.device"})

    def defaults(self) -> dict[str, Any]:
        return {"config": {"steps": 10, "device": "auto", "added_later": 1}}


def _config(**changes: Any) -> dict[str, Any]:
    return {"config": {"steps": 10, "device": "cpu", "added_later": 1, **changes}, "data": "d", "note": "free"}


def test_a_setting_an_earlier_config_lacks_counts_as_its_default(tmp_path: Path) -> None:
    old = _config()
    del old["config"]["added_later"]
    folder = _Kind(tmp_path)
    folder.write_config(old)
    folder.check_same_run(_config())
    with pytest.raises(PrefMoEError, match="other settings \\(config.added_later 1 -> 2\\)"):
        folder.check_same_run(_config(added_later=2))


def test_a_setting_left_out_at_its_default_on_either_side_is_the_same_setting() -> None:
    assert setting_changes({"a": {"x": 1}}, {"a": {}}, {"a": {"x": 1}}) == []
    assert setting_changes({"a": {}}, {"a": {"x": 2}}, {"a": {"x": 1}}) == ["a.x 1 -> 2"]
    assert setting_changes({"a": 1, "gone": 3}, {"a": 1}) == ["gone 3 -> null"]  # a stored-only entry counts too


def test_only_now_judges_the_keys_now_has_at_every_level_and_ignore_keys_at_any_depth() -> None:
    from prefmoe.run_folder import setting_diff

    stored = {"a": 1, "gone": 3, "n": {"x": 1, "old": 2, "log_every": 5}}
    now = {"a": 2, "n": {"x": 1, "new": 4, "log_every": 6}, "d": {"y": 1}}
    assert setting_diff(stored, now, only_now=True, ignore_keys=("log_every",)) == {
        "a": (1, 2), "n.new": (None, 4), "d.y": (None, 1)}  # `gone` and `n.old` are the record's alone
    both = setting_diff(stored, now, ignore=("n.log_every",))
    assert both == {"a": (1, 2), "n.new": (None, 4), "n.old": (2, None), "d": (None, {"y": 1}), "gone": (3, None)}


def test_a_sweep_record_is_held_against_the_fields_the_presets_give_now() -> None:
    from prefmoe.experiments.sweep import changed_settings

    used = {"steps": 100, "removed": 1, "inner": {"lr": 0.1, "checkpoint_every": 10}}
    assert changed_settings(used, {"steps": 100, "inner": {"lr": 0.1, "checkpoint_every": 99}}) == {}
    assert changed_settings(used, {"steps": 200, "inner": {"lr": 0.2}}) == {"steps": (100, 200),
                                                                          "inner.lr": (0.1, 0.2)}
    assert changed_settings(None, {"steps": 1}) == {} and changed_settings(used, None) == {}


def test_ignored_and_non_identity_entries_may_change_and_the_rest_may_not(tmp_path: Path) -> None:
    folder = _Kind(tmp_path)
    folder.claim(_config())
    folder.claim({**_config(device="cuda"), "note": "other"})
    message = f"{tmp_path}: holds a run with other settings (data \"d\" -> \"e\")"
    with pytest.raises(PrefMoEError, match=re.escape(message)):
        folder.claim({**_config(), "data": "e"})


def test_an_unreadable_config_says_it_names_the_run(tmp_path: Path) -> None:
    (tmp_path / "config.json").write_text("{truncated")
    with pytest.raises(PrefMoEError, match="not valid JSON.*restore it, or use another --out"):
        RunFolder(tmp_path).check_same_run({})


def test_metrics_are_appended_without_rewriting_earlier_rows(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path)
    folder.append_metrics({"step": 1, "loss": 0.5}, columns=["step", "loss", "score"])
    first = folder.metrics_path.read_bytes()
    inode = folder.metrics_path.stat().st_ino
    folder.append_metrics({"step": 2, "score": 3.0, "not_a_column": 9})
    assert folder.metrics_path.read_bytes().startswith(first) and folder.metrics_path.stat().st_ino == inode
    assert folder.metrics_rows() == [{"step": "1", "loss": "0.5", "score": ""},
                                     {"step": "2", "loss": "", "score": "3.0"}]


def test_truncating_keeps_the_rows_a_checkpoint_saw_and_drops_a_row_cut_short(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path)
    for step in (1, 2, 3):
        folder.append_metrics({"step": step, "kind": "train", "loss": step / 10})
    with folder.metrics_path.open("a") as fh:
        fh.write("4,tra")  # a kill mid-row
    assert [r["step"] for r in folder.metrics_rows()] == ["1", "2", "3"]
    folder.truncate_metrics(2)
    assert folder.metrics_path.read_text() == "step,kind,loss\n1,train,0.1\n2,train,0.2\n"
