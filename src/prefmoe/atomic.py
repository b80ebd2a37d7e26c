"""Atomic file writes: write to a temporary file in the target's folder, then rename it into place.

A crash or a kill never leaves a half-written file at the target path, and an existing file is only replaced
by a complete new one. A write the file system refuses (full, read-only, no permission, a folder in the way) is
one PrefMoEError naming the target, and the temporary file is gone. New files get the mode the umask gives (0644
under umask 022), like any file a program opens for writing. `read_json` reads back what `write_json` wrote, with
one PrefMoEError for a missing, truncated or garbled file.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from prefmoe.errors import PrefMoEError, first_line


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike[str], suffix: str | None = None, what: str = "it") -> Iterator[Path]:
    """Yield a temporary path next to `target`; on success it is renamed onto `target`, on error removed.

    An OSError raised while the file is made (by the caller's writing too) becomes a PrefMoEError
    "TARGET: cannot write WHAT (reason)".
    """
    target = Path(target)
    if target.is_dir():
        raise PrefMoEError(f"{target}: is a folder; give the name of a file to write")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp_path = _new_temp_file(target, suffix or ".tmp")
    except OSError as exc:
        raise PrefMoEError(f"{target}: cannot write {what} ({os_error_text(exc)})") from None
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        if isinstance(exc, OSError):
            raise PrefMoEError(f"{target}: cannot write {what} ({os_error_text(exc)}); the file is unchanged") from None
        raise


def write_bytes(target: str | os.PathLike[str], data: bytes, what: str = "it") -> None:
    with atomic_path(target, what=what) as tmp:
        tmp.write_bytes(data)


def write_text(target: str | os.PathLike[str], text: str) -> None:
    with atomic_path(target) as tmp:
        tmp.write_text(text)


def json_text(obj: Any) -> str:
    """The text `write_json` writes (and the command line prints) for `obj`: standard JSON, keys sorted.

    A NaN or an infinity anywhere in `obj` (a share of nothing, a metric with no data) is written as null, which
    is what every reader of these files takes for "not defined"; Python's own NaN token is not JSON, and jq or
    a browser refuse a file that holds one.
    """
    return json.dumps(json_value(obj), indent=2, sort_keys=True, allow_nan=False) + "\n"


def json_value(obj: Any) -> Any:
    """`obj` as plain JSON values: numpy scalars and arrays (anything with `tolist`) as numbers and lists, paths as
    strings, tuples as lists, and every non-finite float as None. Any other type is left for `json.dumps` to
    refuse."""
    if isinstance(obj, dict):
        return {k: json_value(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_value(v) for v in obj]
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if hasattr(obj, "tolist"):
        return json_value(obj.tolist())
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj


def write_json(target: str | os.PathLike[str], obj: Any) -> None:
    write_text(target, json_text(obj))


def read_text(path: str | os.PathLike[str], what: str = "a text file") -> str:
    """The UTF-8 text of `path`; a missing, unreadable or non-UTF-8 file, or a folder, is one PrefMoEError naming
    the file and `what` it should have been."""
    path = Path(path)
    try:
        return path.read_text()
    except FileNotFoundError:
        raise PrefMoEError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise PrefMoEError(f"{path}: is a folder, expected {what}") from None
    except OSError as exc:
        raise PrefMoEError(f"{path}: cannot read it ({os_error_text(exc)})") from None
    except UnicodeDecodeError:
        raise PrefMoEError(f"{path}: not UTF-8 text, expected {what}; truncated or corrupt") from None


JSON_ERRORS = (ValueError, RecursionError)
"""What `json.loads` raises on text it cannot read: a syntax error (JSONDecodeError, a ValueError), an integer of more
digits than Python reads (ValueError), nesting deeper than the recursion limit (RecursionError)."""


def json_problem(exc: Exception) -> str:
    """What is wrong with the text `json.loads` refused with `exc` (one of JSON_ERRORS), in a few words."""
    if isinstance(exc, json.JSONDecodeError):
        return f"{exc.msg} at line {exc.lineno}"
    if isinstance(exc, RecursionError):
        return "nested too deeply"
    return first_line(exc)


def read_json(path: str | os.PathLike[str], expect: type = dict) -> Any:
    """The JSON value in `path`, which must be an `expect` (a dict unless told otherwise); a missing, unreadable,
    truncated or garbled file, or another kind of value, is one PrefMoEError naming the file."""
    path = Path(path)
    text = read_text(path, "a JSON file")
    try:
        value = json.loads(text)
    except JSON_ERRORS as exc:
        raise PrefMoEError(f"{path}: not valid JSON ({json_problem(exc)}); truncated or corrupt") from None
    if not isinstance(value, expect):
        raise PrefMoEError(f"{path}: holds a JSON {_JSON_KINDS.get(type(value), type(value).__name__)}, expected "
                           f"a JSON {_JSON_KINDS.get(expect, expect.__name__)}")
    return value


_JSON_KINDS = {dict: "object", list: "array", str: "string", int: "number", float: "number", bool: "true/false",
               type(None): "null"}


def os_error_text(exc: OSError) -> str:
    """What the file system said, without the temporary file's name."""
    return exc.strerror or str(exc) or type(exc).__name__


def _new_temp_file(target: Path, suffix: str) -> Path:
    """An empty new file `.NAME.RANDOM.SUFFIX` beside `target`, created with mode 0666 less the umask."""
    for _ in range(100):
        path = target.with_name(f".{target.name}.{secrets.token_hex(4)}{suffix}")
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return path
    raise FileExistsError(f"no free temporary name beside {target}")

