"""The pool file: one safetensors file holding the per-label arrays and a JSON header.

The safetensors metadata (str -> str) has the key `prefmoe_pool`, whose JSON value holds the format version,
the segment length and the pool's metadata (dataset fingerprint, source, env id, task, the crowd configuration
that made it, provenance), and the SHA-256 of the arrays (digest.py), checked on load (pools written before
checksums have none and load unchecked). Arrays that are None are simply absent. No pickle anywhere.
This module reads and writes the fields of a pool; `PreferencePool.save` / `load` (prefs/pool.py) call it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load, save

from prefmoe import digest
from prefmoe.atomic import JSON_ERRORS, json_problem, json_value, os_error_text, write_bytes
from prefmoe.errors import PrefMoEError, first_line

FORMAT = "prefmoe-pool"
FORMAT_VERSION = 1
HEADER_KEY = "prefmoe_pool"
# Per-label arrays besides start0 / start1 / label, in file order; each is None or has one row per label.
OPTIONAL_ARRAYS = ("annotator", "query_order", "pair_id", "gt_label", "annotator_type", "corrupted", "p_second")
ARRAY_DTYPES = {
    "start0": np.int64, "start1": np.int64, "label": np.float32, "annotator": np.int64, "query_order": np.int64,
    "pair_id": np.int64, "gt_label": np.float32, "annotator_type": np.int64, "corrupted": np.bool_,
    "p_second": np.float32,
}
REQUIRED_ARRAYS = ("start0", "start1", "label")


def write_pool_file(path: str | os.PathLike[str], arrays: dict[str, np.ndarray | None], segment_len: int,
                    metadata: dict[str, Any]) -> Path:
    """Write a (validated) pool's arrays, None ones left out, and header atomically to `path` (a complete file or
    none)."""
    path = Path(path)
    stored = {name: np.ascontiguousarray(arrays[name], dtype=ARRAY_DTYPES[name])
              for name in (*REQUIRED_ARRAYS, *OPTIONAL_ARRAYS) if arrays.get(name) is not None}
    header = {"format": FORMAT, "format_version": FORMAT_VERSION, "segment_len": int(segment_len),
              "n_labels": int(stored["label"].shape[0]), "metadata": metadata}
    try:
        text = json.dumps(json_value(header), sort_keys=True, allow_nan=False)
    except TypeError as exc:
        raise PrefMoEError(f"{path}: pool metadata is not JSON-serializable ({exc})") from None
    write_bytes(path, digest.with_digest(lambda meta: save(stored, metadata=meta), {HEADER_KEY: text}))
    return path


def read_pool_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The PreferencePool fields a pool file holds: every array (absent optional ones None), `segment_len` and
    `metadata`. Every problem is a PrefMoEError; the caller validates the values."""
    path = Path(path)
    if not path.exists():
        raise PrefMoEError(f"{path}: no such pool file")
    if not path.is_file():
        raise PrefMoEError(f"{path}: not a file")
    data = _read(path)
    try:
        arrays = load(data)
    except (SafetensorError, ValueError) as exc:
        raise PrefMoEError(f"{path}: not a readable pool file, truncated or corrupt ({first_line(exc)})") from None
    header = _header(data, path)
    digest.verify(data, str(path))
    unknown = sorted(set(arrays) - set(ARRAY_DTYPES))
    if unknown:
        raise PrefMoEError(f"{path}: unknown array(s) {', '.join(unknown)} in the pool file")
    missing = [k for k in REQUIRED_ARRAYS if k not in arrays]
    if missing:
        raise PrefMoEError(f"{path}: pool file lacks array(s) {', '.join(missing)}")
    if arrays["label"].shape[:1] != (header.get("n_labels"),):
        raise PrefMoEError(f"{path}: header says {header.get('n_labels')} labels, the arrays hold "
                           f"{arrays['label'].shape[:1]}")
    metadata = header.get("metadata")
    if not isinstance(metadata, dict):
        raise PrefMoEError(f"{path}: pool header has no metadata object")
    return {**{name: arrays.get(name) for name in (*REQUIRED_ARRAYS, *OPTIONAL_ARRAYS)},
            "segment_len": header.get("segment_len"), "metadata": metadata}

def read_header(path: Path) -> dict[str, Any]:
    """The JSON header of a pool file."""
    return _header(_read(path), path)


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise PrefMoEError(f"{path}: cannot read the pool file ({os_error_text(exc)})") from None


def _header(data: bytes, path: Path) -> dict[str, Any]:
    try:
        meta = digest.metadata(data)
    except ValueError as exc:
        raise PrefMoEError(f"{path}: not a readable pool file, truncated or corrupt ({first_line(exc)})") from None
    if HEADER_KEY not in meta:
        raise PrefMoEError(f"{path}: a safetensors file but not a prefmoe pool (no '{HEADER_KEY}' header)")
    try:
        header = json.loads(meta[HEADER_KEY])
    except JSON_ERRORS as exc:
        raise PrefMoEError(f"{path}: pool header is not valid JSON ({json_problem(exc)})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise PrefMoEError(f"{path}: pool header has the wrong format tag")
    version = header.get("format_version")
    if version != FORMAT_VERSION:
        raise PrefMoEError(f"{path}: pool format version {version!r}; this prefmoe reads version {FORMAT_VERSION}")
    return header
