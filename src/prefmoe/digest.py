"""Content checksums of safetensors files (pools, checkpoints): SHA-256 over every tensor's name, dtype, shape and
bytes and every metadata entry, kept in the file's own metadata under `prefmoe_sha256`.

The digest covers all of the file's content but itself, and does not depend on how the tensors are laid out in the
file. A file that records one is checked when it is read; a file written before checksums loads as before,
unchecked.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from typing import Any

from prefmoe.errors import PrefMoEError

DIGEST_KEY = "prefmoe_sha256"


def header(data: bytes) -> dict[str, Any]:
    """The JSON header of a safetensors buffer (tensor entries and `__metadata__`); ValueError when malformed."""
    if len(data) < 8:
        raise ValueError("shorter than a safetensors header")
    n = int.from_bytes(data[:8], "little")
    if n > len(data) - 8:
        raise ValueError("header longer than the file")
    doc = json.loads(bytes(data[8 : 8 + n]))
    if not isinstance(doc, dict):
        raise ValueError("header is not a JSON object")
    return doc


def metadata(data: bytes) -> dict[str, str]:
    """The str -> str metadata of a safetensors buffer ({} when it has none)."""
    meta = header(data).get("__metadata__") or {}
    if not isinstance(meta, dict):
        raise ValueError("metadata is not a JSON object")
    return meta


def content_digest(data: bytes) -> str:
    """SHA-256 (hex) of a safetensors buffer's metadata (but the digest) and tensors, each in name order."""
    doc = header(data)
    body = memoryview(data)[8 + int.from_bytes(data[:8], "little"):]
    meta = {k: v for k, v in (doc.get("__metadata__") or {}).items() if k != DIGEST_KEY}
    h = hashlib.sha256(json.dumps(meta, sort_keys=True).encode())
    for name in sorted(k for k in doc if k != "__metadata__"):
        info = doc[name]
        start, end = info["data_offsets"]
        h.update(json.dumps([name, info["dtype"], info["shape"], end - start]).encode())
        h.update(body[start:end])
    return h.hexdigest()


def with_digest(serialize: Callable[[dict[str, str]], bytes], meta: dict[str, str]) -> bytes:
    """The bytes of `serialize(metadata)` whose metadata also records the digest of their content, with the header
    written in sorted key order (safetensors writes metadata in hash order, so the same content would not always
    give the same bytes)."""
    digest = content_digest(serialize(meta))
    return _sorted_header(serialize({**meta, DIGEST_KEY: digest}))


def _sorted_header(data: bytes) -> bytes:
    """The same safetensors buffer with its JSON header in sorted key order, padded with spaces as safetensors
    pads it (so the tensor data starts at a multiple of 8 bytes)."""
    n = int.from_bytes(data[:8], "little")
    text = json.dumps(header(data), sort_keys=True, separators=(",", ":")).encode()
    text += b" " * (-(8 + len(text)) % 8)
    return len(text).to_bytes(8, "little") + text + data[8 + n:]


def verify(data: bytes, where: str) -> None:
    """Raise PrefMoEError unless the buffer's content has the digest its metadata records (if it records one).

    Call it on a buffer safetensors has already parsed: its header is then known to be well formed.
    """
    recorded = metadata(data).get(DIGEST_KEY)
    if recorded is None:
        return
    try:
        actual = content_digest(data)
    except (ValueError, KeyError, TypeError) as exc:
        raise PrefMoEError(f"{where}: corrupt file (unreadable header: {exc})") from None
    if actual != recorded:
        raise PrefMoEError(f"{where}: corrupt file: its content does not match the checksum written with it "
                           f"(sha256 {actual[:12]}..., recorded {recorded[:12]}...); restore or recreate it")
