"""CSV export and import of a pool, for people who label pairs by hand.

Columns: pair_id, start0, start1, segment_len, label, annotator, query_order, then the ground-truth columns the
pool has (gt_label, annotator_type, corrupted, p_second). An empty cell is "unknown" (annotator -1, NaN ground
truth). On import only start0, start1 and label are required; labels are 0 (first preferred), 1 (second) or
0.5 (tie).
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from prefmoe.atomic import write_text
from prefmoe.errors import PrefMoEError
from prefmoe.prefs.pool import PreferencePool, dataset_metadata

if TYPE_CHECKING:
    from prefmoe.data.dataset import OfflineDataset

BASE_COLUMNS = ("pair_id", "start0", "start1", "segment_len", "label", "annotator", "query_order")
GT_COLUMNS = ("gt_label", "annotator_type", "corrupted", "p_second")
_INT_COLUMNS = ("pair_id", "start0", "start1", "segment_len", "annotator", "query_order", "annotator_type")


def export_csv(pool: PreferencePool, path: str | os.PathLike[str]) -> Path:
    """Write one row per label (atomically)."""
    path = Path(path)
    gt_columns = [c for c in GT_COLUMNS if getattr(pool, c) is not None]
    columns = [*BASE_COLUMNS, *gt_columns]
    data = {
        "pair_id": pool.pair_ids(), "start0": pool.start0, "start1": pool.start1,
        "segment_len": np.full(pool.n_labels, int(pool.segment_len)), "label": pool.label,
        "annotator": pool.annotators(), "query_order": pool.query_order,
        **{c: getattr(pool, c) for c in gt_columns},
    }
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for i in range(pool.n_labels):
        writer.writerow([_cell(data[c], i, c) for c in columns])
    write_text(path, buf.getvalue())
    return path


def import_csv(path: str | os.PathLike[str], dataset: OfflineDataset, segment_len: int | None = None
               ) -> PreferencePool:
    """A pool from a CSV written by `export_csv` or by hand, validated against `dataset`."""
    path = Path(path)
    if not path.is_file():
        raise PrefMoEError(f"{path}: no such file")
    rows, header = _read_rows(path)
    missing = [c for c in ("start0", "start1", "label") if c not in header]
    if missing:
        raise PrefMoEError(f"{path}: missing column(s) {', '.join(missing)} (has: {', '.join(header)})")
    columns = {c: _column(rows, c, path) for c in (*BASE_COLUMNS, *GT_COLUMNS) if c in header}
    length = segment_len
    if "segment_len" in columns:
        lengths = columns.pop("segment_len")
        known = np.unique(lengths[~np.isnan(lengths)])
        if known.size > 1:
            raise PrefMoEError(f"{path}: rows have different segment lengths {known.astype(int).tolist()}")
        if known.size == 1:
            if length is not None and int(known[0]) != length:
                raise PrefMoEError(f"{path}: the file's segment_len is {int(known[0])}, but {length} was given")
            length = int(known[0])
    if length is None:
        raise PrefMoEError(f"{path}: no segment_len column; give the segment length")
    for c in ("start0", "start1", "label"):
        if np.isnan(columns[c]).any():
            line = int(np.flatnonzero(np.isnan(columns[c]))[0]) + 2
            raise PrefMoEError(f"{path}: line {line}: column {c} is empty")
    n = len(rows)
    pool = PreferencePool(
        start0=columns["start0"].astype(np.int64), start1=columns["start1"].astype(np.int64),
        label=columns["label"].astype(np.float32), segment_len=int(length),
        annotator=_ints(columns.get("annotator"), -1), query_order=_ints(columns.get("query_order"), -1),
        pair_id=_ints(columns.get("pair_id"), None, np.arange(n)),
        gt_label=_floats(columns.get("gt_label")), annotator_type=_ints(columns.get("annotator_type"), -1),
        corrupted=None if "corrupted" not in columns else np.nan_to_num(columns["corrupted"]).astype(bool),
        p_second=_floats(columns.get("p_second")),
        metadata={**dataset_metadata(dataset), "crowd": None, "provenance": {"format": "csv", "file": str(path)}},
        source=str(path),
    )
    pool.validate(dataset)
    return pool


def _read_rows(path: Path) -> tuple[list[dict[str, str]], list[str]]:
    """(rows as {column: text}, column names) of a CSV file; a UTF-8 byte-order mark and spaces around column names
    are dropped, a repeated column or a row with more filled cells than the header has columns is refused."""
    try:
        lines = list(csv.reader(path.read_text(encoding="utf-8-sig").splitlines()))
    except OSError as exc:
        raise PrefMoEError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise PrefMoEError(f"{path}: not a readable CSV file ({exc})") from None
    lines = [cells for cells in lines if cells]  # blank lines, as csv.DictReader skips them
    if len(lines) < 2:
        raise PrefMoEError(f"{path}: no label rows")
    header = [name.strip() for name in lines[0]]
    repeated = sorted({name for name in header if header.count(name) > 1})
    if repeated:
        raise PrefMoEError(f"{path}: column(s) {', '.join(map(repr, repeated))} appear more than once in the header")
    rows = []
    for i, cells in enumerate(lines[1:]):
        if len(cells) > len(header) and any(c.strip() for c in cells[len(header):]):
            raise PrefMoEError(f"{path}: line {i + 2} has {len(cells)} cells, the header names {len(header)} columns")
        rows.append(dict(zip(header, cells, strict=False)))
    return rows, header


_EXACT_INT = 2**53
"""The largest integer a float64 (a column's values) holds exactly, with every integer below it."""


def _cell(arr: np.ndarray | None, i: int, column: str) -> str:
    if arr is None:
        return ""
    value = arr[i]
    if column == "corrupted":
        return "1" if value else "0"
    if column in _INT_COLUMNS:
        return str(int(value))
    value = float(value)
    return "" if math.isnan(value) else repr(value)


def _column(rows: list[dict[str, str]], column: str, path: Path) -> np.ndarray:
    """(N,) float64 values of a column; empty cells are NaN, anything non-numeric is an error naming the line, and so
    is an infinite value, or in an integer column a value that is not an integer a float holds exactly (|x| > 2^53,
    `nan`). In other columns `nan` is an empty cell."""
    out = np.empty(len(rows), dtype=np.float64)
    for i, row in enumerate(rows):
        text = (row.get(column) or "").strip()
        if text == "":
            out[i] = np.nan
            continue
        try:
            value = float(text)
        except ValueError:
            raise PrefMoEError(f"{path}: line {i + 2}: column {column} is {text!r}, not a number") from None
        if math.isinf(value):
            raise PrefMoEError(f"{path}: line {i + 2}: column {column} is {text!r}, not a finite number")
        if column in _INT_COLUMNS and not (abs(value) <= _EXACT_INT and value == int(value)):
            raise PrefMoEError(f"{path}: line {i + 2}: column {column} is {text!r}, not an integer")
        out[i] = value
    return out


def _ints(values: np.ndarray | None, fill: int | None, default: np.ndarray | None = None) -> np.ndarray | None:
    """An all-empty column is an absent one."""
    if values is None or np.isnan(values).all():
        return default
    if fill is None:
        fill_values = default if default is not None else np.full(values.size, -1)
        return np.where(np.isnan(values), fill_values, values).astype(np.int64)
    return np.where(np.isnan(values), fill, values).astype(np.int64)


def _floats(values: np.ndarray | None) -> np.ndarray | None:
    return None if values is None or np.isnan(values).all() else values.astype(np.float32)
