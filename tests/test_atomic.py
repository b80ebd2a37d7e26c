from __future__ import annotations

import errno
import json
import math
import os
import re
from pathlib import Path

import numpy as np
import pytest

from prefmoe.atomic import atomic_path, json_text, read_json, write_json, write_text
from prefmoe.errors import PrefMoEError
from tests.hostile.filesystems import leftovers, needs_mount, needs_read_only, read_only_folder, small_filesystem


@pytest.fixture
def umask() -> object:
    old = os.umask(0o022)
    yield lambda mask: os.umask(mask)
    os.umask(old)


def test_written_files_get_the_mode_the_umask_gives(tmp_path: Path, umask) -> None:
    write_json(tmp_path / "a.json", {"x": 1})
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644
    umask(0o002)
    write_text(tmp_path / "b.txt", "x")
    assert (tmp_path / "b.txt").stat().st_mode & 0o777 == 0o664


def test_a_failed_write_leaves_the_old_file_and_no_temporary_file(tmp_path: Path) -> None:
    write_text(tmp_path / "a.txt", "old")
    with pytest.raises(RuntimeError), atomic_path(tmp_path / "a.txt") as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert (tmp_path / "a.txt").read_text() == "old"
    assert leftovers(tmp_path) == []


def test_an_os_error_while_writing_is_one_line_naming_the_target(tmp_path: Path, monkeypatch) -> None:
    write_text(tmp_path / "a.txt", "old")

    def full(self: Path, data: str, *args: object, **kwargs: object) -> int:
        with open(self, "w") as f:
            f.write(data[:1])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(Path, "write_text", full)
    with pytest.raises(PrefMoEError, match=r"a.txt: cannot write it \(No space left on device\); the file is "
                                           r"unchanged$"):
        write_text(tmp_path / "a.txt", "new")
    monkeypatch.undo()
    assert (tmp_path / "a.txt").read_text() == "old"
    assert leftovers(tmp_path) == []


def test_a_folder_where_the_file_should_be_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "out").mkdir()
    with pytest.raises(PrefMoEError, match=r"out: is a folder; give the name of a file to write"):
        write_text(tmp_path / "out", "x")


def test_a_file_where_a_folder_should_be_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    with pytest.raises(PrefMoEError, match=r"f/sub/a.txt: cannot write it \(Not a directory\)"):
        write_text(tmp_path / "f" / "sub" / "a.txt", "x")


@needs_mount
def test_a_full_disk_is_a_clear_error_and_leaves_no_temporary_file(tmp_path: Path) -> None:
    with small_filesystem(tmp_path / "full", "16k") as full:
        write_text(full / "a.txt", "old")
        with pytest.raises(PrefMoEError, match=r"a.txt: cannot write it \(No space left on device\)"):
            write_text(full / "a.txt", "x" * 100_000)
        assert (full / "a.txt").read_text() == "old"
        assert leftovers(full) == []


@needs_read_only
def test_a_read_only_folder_is_a_clear_error(tmp_path: Path) -> None:
    with read_only_folder(tmp_path / "ro") as ro:
        with pytest.raises(PrefMoEError, match=r"ro/a.json: cannot write it \((Read-only file system|Permission "
                                               r"denied)\)"):
            write_json(ro / "a.json", {})
        assert list(ro.iterdir()) == []


def _strict(text: str):
    def refuse(token: str):
        raise AssertionError(f"{token} is not JSON")
    return json.loads(text, parse_constant=refuse)


def test_written_json_is_standard_with_null_for_every_non_finite_number(tmp_path: Path) -> None:
    value = {"share": math.nan, "ratio": [math.inf, 1.5, -math.inf], "f32": np.float32("nan"),
             "f64": np.float64(2.0), "array": np.array([1.0, np.nan]), "pair": (np.int64(3), math.nan),
             "nested": {"ok": 0.25, "path": tmp_path}}
    write_json(tmp_path / "m.json", value)
    text = (tmp_path / "m.json").read_text()
    expected = {"share": None, "ratio": [None, 1.5, None], "f32": None, "f64": 2.0, "array": [1.0, None],
                "pair": [3, None], "nested": {"ok": 0.25, "path": str(tmp_path)}}
    assert _strict(text) == expected
    assert read_json(tmp_path / "m.json") == expected
    assert _strict(json_text([math.nan])) == [None]


def test_a_value_json_cannot_hold_is_refused_and_nothing_is_written(tmp_path: Path) -> None:
    with pytest.raises(TypeError):
        write_json(tmp_path / "m.json", {"x": object()})
    assert not (tmp_path / "m.json").exists()


@pytest.mark.parametrize(("text", "problem"), [
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ('{"n": ' + "1" * 5000 + "}", "Exceeds the limit (4300 digits) for integer string conversion"),
])
def test_json_nested_too_deeply_or_with_a_number_too_long_to_read_is_one_line_naming_the_file(tmp_path: Path, text,
                                                                                              problem) -> None:
    (tmp_path / "m.json").write_text(text)
    with pytest.raises(PrefMoEError, match=rf"m\.json: not valid JSON \({re.escape(problem)}"):
        read_json(tmp_path / "m.json")
