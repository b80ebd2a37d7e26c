"""The pool file: one safetensors file holding the per-label arrays and a JSON header.

The safetensors metadata (str -> str) has the key `prefmoe_pool`, whose JSON value holds the format version,
the segment length and the pool's metadata (dataset fingerprint, source, env id, task, the crowd configuration
that made it, provenance), and the SHA-256 of the arrays (digest.py), checked on load (pools written before
checksums have none and load unchecked). Arrays that are None are simply absent. No pickle anywhere.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load, save

from prefmoe import digest
from prefmoe.atomic import _json_default, os_error_text, write_bytes
from prefmoe.data.hdf5 import _short
from prefmoe.errors import PrefMoEError
from prefmoe.prefs.pool import ARRAY_DTYPES, OPTIONAL_ARRAYS, PreferencePool

if TYPE_CHECKING:
    from prefmoe.data.dataset import OfflineDataset

FORMAT = "prefmoe-pool"
FORMAT_VERSION = 1
HEADER_KEY = "prefmoe_pool"


def save_pool(pool: PreferencePool, path: str | os.PathLike[str]) -> Path:
    """Validate `pool` and write it atomically to `path` (a complete file or none)."""
    pool.validate()
    path = Path(path)
    arrays = {}
    for name in ("start0", "start1", "label", *OPTIONAL_ARRAYS):
        arr = getattr(pool, name)
        if arr is not None:
            arrays[name] = np.ascontiguousarray(arr, dtype=ARRAY_DTYPES[name])
    header = {"format": FORMAT, "format_version": FORMAT_VERSION, "segment_len": int(pool.segment_len),
              "n_labels": pool.n_labels, "metadata": pool.metadata}
    try:
        text = json.dumps(header, sort_keys=True, default=_json_default)
    except TypeError as exc:
        raise PrefMoEError(f"{path}: pool metadata is not JSON-serializable ({exc})") from None
    write_bytes(path, digest.with_digest(lambda meta: save(arrays, metadata=meta), {HEADER_KEY: text}))
    return path


def load_pool(path: str | os.PathLike[str], dataset: OfflineDataset | None = None) -> PreferencePool:
    """Read a pool file; with `dataset`, also check the pool was built for it. Every problem is a PrefMoEError."""
    path = Path(path)
    if not path.exists():
        raise PrefMoEError(f"{path}: no such pool file")
    if not path.is_file():
        raise PrefMoEError(f"{path}: not a file")
    data = _read(path)
    try:
        arrays = load(data)
    except (SafetensorError, ValueError) as exc:
        raise PrefMoEError(f"{path}: not a readable pool file, truncated or corrupt ({_short(exc)})") from None
    header = _header(data, path)
    digest.verify(data, str(path))
    unknown = sorted(set(arrays) - set(ARRAY_DTYPES))
    if unknown:
        raise PrefMoEError(f"{path}: unknown array(s) {', '.join(unknown)} in the pool file")
    missing = [k for k in ("start0", "start1", "label") if k not in arrays]
    if missing:
        raise PrefMoEError(f"{path}: pool file lacks array(s) {', '.join(missing)}")
    if arrays["label"].shape[:1] != (header.get("n_labels"),):
        raise PrefMoEError(f"{path}: header says {header.get('n_labels')} labels, the arrays hold "
                           f"{arrays['label'].shape[:1]}")
    metadata = header.get("metadata")
    if not isinstance(metadata, dict):
        raise PrefMoEError(f"{path}: pool header has no metadata object")
    pool = PreferencePool(
        start0=arrays["start0"], start1=arrays["start1"], label=arrays["label"],
        segment_len=header.get("segment_len"),  # type: ignore[arg-type]  (validated below)
        **{name: arrays.get(name) for name in OPTIONAL_ARRAYS},
        metadata=metadata, source=str(path),
    )
    pool.validate(dataset)
    return pool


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
        raise PrefMoEError(f"{path}: not a readable pool file, truncated or corrupt ({_short(exc)})") from None
    if HEADER_KEY not in meta:
        raise PrefMoEError(f"{path}: a safetensors file but not a prefmoe pool (no '{HEADER_KEY}' header)")
    try:
        header = json.loads(meta[HEADER_KEY])
    except json.JSONDecodeError as exc:
        raise PrefMoEError(f"{path}: pool header is not valid JSON ({exc})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise PrefMoEError(f"{path}: pool header has the wrong format tag")
    version = header.get("format_version")
    if version != FORMAT_VERSION:
        raise PrefMoEError(f"{path}: pool format version {version!r}; this prefmoe reads version {FORMAT_VERSION}")
    return header
