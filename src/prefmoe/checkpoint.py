"""Checkpoints without pickle: tensors in safetensors, everything else in JSON.

`flatten_state` splits a nested state (model and optimizer state dicts, RNG states, counters) into a flat dict of
tensors and a JSON skeleton that points at them; `unflatten_state` puts it back together. A NaN or an infinity
(a best loss before the first validation) is stored as {"__float__": "inf"}, since standard JSON has no token for
it and the run must resume with the very same value. The safetensors file
records the SHA-256 of its tensors and of the JSON file beside it (digest.py); a pair that no longer matches them
(a flipped byte, a truncated or replaced file) is a PrefMoEError when it is loaded. Pairs written before
checksums load unchecked.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load, save

from prefmoe import digest
from prefmoe.atomic import atomic_path, json_text, write_bytes
from prefmoe.errors import PrefMoEError, first_line

_TENSOR = "__tensor__"
_FLOAT = "__float__"
JSON_DIGEST_KEY = "prefmoe_json_sha256"  # in the safetensors metadata: the SHA-256 of the JSON file's text


def flatten_state(state: Any, prefix: str = "") -> tuple[dict[str, torch.Tensor], Any]:
    """(tensors, skeleton): every tensor or ndarray in `state` replaced by {"__tensor__": key}."""
    tensors: dict[str, torch.Tensor] = {}

    def walk(obj: Any, path: str) -> Any:
        if isinstance(obj, torch.Tensor | np.ndarray):
            t = torch.as_tensor(obj).detach().cpu().contiguous()
            tensors[path] = t.clone() if t.data_ptr() in {v.data_ptr() for v in tensors.values()} else t
            return {_TENSOR: path, "numpy": isinstance(obj, np.ndarray)}
        if isinstance(obj, dict):
            keys = list(obj)
            return {"__dict__": [[_key_json(k), walk(obj[k], f"{path}.{k}" if path else str(k))] for k in keys]}
        if isinstance(obj, list | tuple):
            return {"__list__": [walk(v, f"{path}.{i}") for i, v in enumerate(obj)], "tuple": isinstance(obj, tuple)}
        if isinstance(obj, np.generic):
            obj = obj.item()
        if isinstance(obj, float) and not math.isfinite(obj):
            return {_FLOAT: repr(obj)}
        if obj is None or isinstance(obj, bool | int | float | str):
            return obj
        raise TypeError(f"cannot checkpoint a {type(obj).__name__} at {path!r}")

    return tensors, walk(state, prefix)


def unflatten_state(tensors: dict[str, torch.Tensor], skeleton: Any) -> Any:
    def walk(node: Any) -> Any:
        if isinstance(node, dict):
            if _TENSOR in node:
                t = tensors[node[_TENSOR]]
                return t.numpy() if node.get("numpy") else t
            if _FLOAT in node:
                return float(node[_FLOAT])
            if "__dict__" in node:
                return {_key_from_json(k): walk(v) for k, v in node["__dict__"]}
            if "__list__" in node:
                items = [walk(v) for v in node["__list__"]]
                return tuple(items) if node.get("tuple") else items
        return node

    return walk(skeleton)


def save_checkpoint(path: str | os.PathLike[str], state: Any, meta: dict[str, Any] | None = None) -> Path:
    """Write `<path>.safetensors` and `<path>.json` atomically (the JSON last: it marks the pair complete).

    Both files are complete on disk before either is renamed into place, so a kill can split a pair only in the
    moment between the two renames.
    """
    base = Path(path)
    tensors, skeleton = flatten_state(state)
    text = json_text({"skeleton": skeleton, "meta": meta or {}})
    data = digest.with_digest(lambda md: save(tensors, metadata=md), {JSON_DIGEST_KEY: _sha256(text)})
    with atomic_path(base.with_name(base.name + ".json")) as json_tmp:
        json_tmp.write_text(text)
        write_bytes(base.with_name(base.name + ".safetensors"), data)
    return base


def load_checkpoint(path: str | os.PathLike[str]) -> tuple[Any, dict[str, Any]]:
    """(state, meta) from a pair written by save_checkpoint; a missing, broken or altered pair raises
    PrefMoEError."""
    base = Path(path)
    js, st = base.with_name(base.name + ".json"), base.with_name(base.name + ".safetensors")
    if not js.exists() or not st.exists():
        raise PrefMoEError(f"{base}: checkpoint not found (expected {js.name} and {st.name})")
    try:
        text, data = js.read_text(), st.read_bytes()
        tensors = load(data)
        digest.verify(data, str(st))
        recorded = digest.metadata(data).get(JSON_DIGEST_KEY)
        if recorded is not None and recorded != _sha256(text):
            raise PrefMoEError(f"{js}: does not match {st.name} (altered, or left by a save that was cut short); "
                               "restore the pair, or delete both files to start that run over")
        doc = json.loads(text)
        return unflatten_state(tensors, doc["skeleton"]), doc.get("meta", {})
    except (OSError, ValueError, KeyError, TypeError, AttributeError, SafetensorError) as exc:
        raise PrefMoEError(f"{base}: corrupt checkpoint ({first_line(exc)[:120]})") from None


def checkpoint_digest(path: str | os.PathLike[str]) -> str:
    """The SHA-256 of a pair's safetensors content (the one it records, else computed; digest.py), read without
    loading the tensors into a model: what tells two checkpoints of one run apart (a run trained again to other
    weights, say). A missing or unreadable file raises PrefMoEError."""
    st = Path(path).with_name(Path(path).name + ".safetensors")
    try:
        data = st.read_bytes()
        return digest.metadata(data).get(digest.DIGEST_KEY) or digest.content_digest(data)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise PrefMoEError(f"{st}: unreadable checkpoint ({first_line(exc)[:120]})") from None


def checkpoint_exists(path: str | os.PathLike[str]) -> bool:
    base = Path(path)
    return base.with_name(base.name + ".json").exists() and base.with_name(base.name + ".safetensors").exists()


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def _key_json(key: Any) -> Any:
    if isinstance(key, bool | int | float | str) or key is None:
        return [type(key).__name__, key]
    raise TypeError(f"cannot checkpoint a dict key of type {type(key).__name__}")


def _key_from_json(key: Any) -> Any:
    kind, value = key
    return {"int": int, "float": float, "str": str, "bool": bool}.get(kind, lambda v: v)(value)
