"""Fuzz every reader of a file a user can hand prefmoe: does a damaged or hostile file only ever give PrefMoEError?

For each reader the script builds a small valid input in a temporary folder (with the tests' fixture helpers and the
library's own writers), then, for `--iterations` rounds, mutates one of its files, calls the reader and sorts the
outcome: accepted (the reader returned), refused (PrefMoEError: the contract's one-line error) or crashed (any other
exception, or a reader that changed the file it read). A mutation is either byte-level (bit flips, truncation,
insertion, deletion, a repeated span, an empty file) or knows the file's format: JSON and YAML values replaced by
extreme numbers (nan, inf, 1e300, 2**63, -1, 10**400, a 5000-digit number) or values of the wrong type, keys dropped
or added, deep nesting; CSV cells, columns and rows; a pool's arrays and header re-saved with a valid checksum;
HDF5 fields with other values, rows, shapes, dtypes or missing; pickled arrays of other values, dtypes, shapes or
containers. Round i of a reader depends only on (--seed, reader, i), so a crash replays on its own.

Prints one row per reader (iterations, accepted, refused, crashed, seconds), or JSON with --json; exits with 1
if anything crashed. The default budget runs in about a minute on one core.

    PYTHONPATH=src .venv/bin/python benchmarks/fuzz_readers.py --iterations 300 --keep /tmp/fuzz-crashes
    PYTHONPATH=src .venv/bin/python benchmarks/fuzz_readers.py --readers csv pool --iterations 1000 --seed 3
    PYTHONPATH=src .venv/bin/python benchmarks/fuzz_readers.py --readers hdf5 --first 2562 --iterations 1 --keep K
(round 2562 of the HDF5 reader hung inside libhdf5 until `prefmoe.data.hdf5_heap`; it is now refused in 0.2 s.)
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import csv
import io
import json
import math
import os
import pickle
import random
import re
import resource
import select
import signal
import sys
import tempfile
import time
import traceback
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from safetensors.numpy import load as load_safetensors
from safetensors.numpy import save as save_safetensors

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # the repository root, for the tests' fixture helpers

from tests.experiments.pipeline_fixtures import tiny_spec  # noqa: E402
from tests.experiments.report_fixtures import (  # noqa: E402
    write_annotator_sweep,
    write_router_sweep,
    write_table_sweep,
)
from tests.hostile.toy_inputs import toy_dataset_and_pool  # noqa: E402
from tests.prefs.unirlhf_files import write_unirlhf  # noqa: E402

from prefmoe import digest  # noqa: E402
from prefmoe.atomic import json_text, write_json  # noqa: E402
from prefmoe.data.dataset import OfflineDataset  # noqa: E402
from prefmoe.data.hdf5 import save_hdf5  # noqa: E402
from prefmoe.data.locate import load_dataset  # noqa: E402
from prefmoe.errors import PrefMoEError, first_line  # noqa: E402
from prefmoe.experiments.pipeline import PipelineConfig  # noqa: E402
from prefmoe.experiments.report import load_sweep, write_report  # noqa: E402
from prefmoe.experiments.report_plots import plot_routing  # noqa: E402
from prefmoe.experiments.spec import SPEC_KEYS, load_spec, resolve_cells  # noqa: E402
from prefmoe.prefs.csv_io import export_csv, import_csv  # noqa: E402
from prefmoe.prefs.pool import PreferencePool  # noqa: E402
from prefmoe.prefs.pool_file import HEADER_KEY  # noqa: E402
from prefmoe.prefs.safe_pickle import SafeUnpickler, load_array  # noqa: E402
from prefmoe.prefs.unirlhf import import_unirlhf  # noqa: E402
from prefmoe.training.run import load_reward_model, train_reward_model  # noqa: E402

Mutator = Callable[[bytes, random.Random], tuple[bytes, str]]
"""(file bytes, this round's generator) -> (mutated bytes, what was done)."""

# ----------------------------------------------------------------------------------------------- the values
EXTREME_NUMBERS: tuple[Any, ...] = (math.nan, math.inf, -math.inf, 1e300, -1e300, 2**63, -(2**63) - 1, 2**64, -1, 0,
                                    10**400, 1e-320, 0.5)
WRONG_VALUES: tuple[Any, ...] = (None, True, False, "", "x", "nan", [], {}, [1, 2], {"a": 1}, [[]])
NUMBER_TEXTS = ("NaN", "Infinity", "-Infinity", "1e999", "-1", "0", "-0", "9" * 30, "1" * 5000, "1e-999", "0.5")
"""What a number in JSON text is replaced by: what Python's json reads as nan / inf, or a number past int64 or past
Python's 4300-digit limit on reading integers."""
CSV_TOKENS = ("nan", "inf", "-inf", "1e300", "9223372036854775808", "-1", "0", "0.5", "2", "", " ", "x", "1e-320",
              "1" * 5000, "0x10", "1_000", "\u0661", "True", '"', "1,2")
NEW_KEYS = ("x", "", "seed", "config", "__metadata__", "model", "format_version")


def _extreme_of(dtype: np.dtype, rng: random.Random) -> Any:
    """An extreme value that an array of `dtype` can hold."""
    if dtype.kind == "f":
        return rng.choice((np.nan, np.inf, -np.inf, np.finfo(dtype).max, -0.0, 0.5, 2.0, -1.0))
    if dtype.kind in "iu":
        info = np.iinfo(dtype)
        return rng.choice((info.min, info.max, 0, 2, min(10**6, int(info.max)), -1 if dtype.kind == "i" else 1))
    if dtype.kind == "b":
        return rng.random() < 0.5
    return rng.choice(("", "x" * 40))


def _poke(arr: np.ndarray, rng: random.Random) -> np.ndarray:
    """A copy with one to three elements set to extreme values (a float copy, for a non-float array, one time in
    four: indices that hold nan)."""
    out = np.array(arr, copy=True)
    if out.dtype.kind in "iub" and rng.random() < 0.25:
        out = out.astype(np.float64)
    if out.size == 0:
        return out
    for _ in range(rng.randint(1, 3)):
        out.flat[rng.randrange(out.size)] = _extreme_of(out.dtype, rng)
    return out


def _reshape(arr: np.ndarray, rng: random.Random) -> np.ndarray:
    """The array with fewer or no rows, an extra or missing dimension, or repeated."""
    shapes: list[Callable[[], np.ndarray]] = [
        lambda: arr[: max(arr.shape[0] - 1, 0)] if arr.ndim else arr.reshape(1),
        lambda: arr[:0],
        lambda: arr.reshape(arr.shape[0], -1, 1) if arr.ndim else arr.reshape(1, 1),
        lambda: np.stack([arr, arr], axis=-1),
        lambda: arr.reshape(-1),
        lambda: np.asarray(arr.flat[0]) if arr.size else arr.reshape(-1),
        lambda: np.concatenate([arr, arr]) if arr.ndim else arr.reshape(1),
    ]
    return np.ascontiguousarray(rng.choice(shapes)())


def _retype(arr: np.ndarray, rng: random.Random, dtypes: Sequence[str]) -> np.ndarray:
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return arr.astype(rng.choice(dtypes))


def _array_mutation(arr: np.ndarray, rng: random.Random, dtypes: Sequence[str]) -> tuple[np.ndarray, str]:
    op = rng.choice(("values", "values", "shape", "dtype"))
    if op == "values":
        return _poke(arr, rng), "values"
    if op == "shape":
        return _reshape(arr, rng), "shape"
    new = _retype(arr, rng, dtypes)
    return new, f"dtype {new.dtype}"


# ----------------------------------------------------------------------------------------------- byte level
def _flip(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    out = bytearray(data)
    for _ in range(rng.randint(1, 8)):
        if out:
            out[rng.randrange(len(out))] ^= 1 << rng.randrange(8)
    return bytes(out), "bytes: bit flips"


def _truncate(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    n = rng.randrange(len(data)) if data else 0
    return data[:n], f"bytes: truncated at {n}"


def _insert(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    at = rng.randrange(len(data) + 1)
    chunk = rng.choice((bytes(rng.randrange(256) for _ in range(rng.randint(1, 16))), b"\x00" * 64, b"\xff" * 8,
                        b"9" * 12, b'"', b",", b"\n", b"\xef\xbb\xbf"))
    return data[:at] + chunk + data[at:], f"bytes: {len(chunk)} inserted at {at}"


def _delete(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    at = rng.randrange(len(data) + 1)
    n = rng.randint(1, 64)
    return data[:at] + data[at + n:], f"bytes: {n} deleted at {at}"


def _repeat(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    at = rng.randrange(len(data) + 1)
    n = rng.randint(1, 256)
    return data[:at] + data[at:at + n] * rng.randint(2, 4) + data[at:], f"bytes: span at {at} repeated"


def _empty(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    return b"", "bytes: empty file"


BYTE_MUTATORS: tuple[Mutator, ...] = (_flip, _flip, _truncate, _insert, _delete, _repeat, _empty)


# ----------------------------------------------------------------------------------------------- JSON and YAML
def _paths(value: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every node's path (keys and list indices) in a JSON tree, the root's () first."""
    out = [path]
    if isinstance(value, dict):
        for k, v in value.items():
            out += _paths(v, (*path, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out += _paths(v, (*path, i))
    return out


def mutate_tree(doc: Any, rng: random.Random) -> tuple[Any, str]:
    """One to three changes to a JSON tree: a node replaced by an extreme number or a value of another type,
    dropped, emptied or repeated, or a key added."""
    doc = copy.deepcopy(doc)
    done = []
    for _ in range(rng.choice((1, 1, 2, 3))):
        path = rng.choice(_paths(doc))
        parent = doc
        for key in path[:-1]:
            parent = parent[key]
        node = parent[path[-1]] if path else doc
        op = rng.choice(("number", "number", "type", "drop", "add", "empty", "repeat"))
        new: Any
        if op == "number":
            new = rng.choice(EXTREME_NUMBERS)
        elif op == "type":
            new = rng.choice(WRONG_VALUES)
        elif op == "drop" and path:
            del parent[path[-1]]
            done.append(f"drop {'.'.join(map(str, path))}")
            continue
        elif op == "add" and isinstance(node, dict):
            node[rng.choice(NEW_KEYS)] = rng.choice((*EXTREME_NUMBERS, *WRONG_VALUES))
            done.append(f"add a key at {'.'.join(map(str, path)) or 'the root'}")
            continue
        elif op == "repeat" and isinstance(node, list) and node:
            new = node + node[: rng.randint(1, len(node))]
        else:
            new = type(node)() if isinstance(node, dict | list | str) else None
            op = "empty"
        if path:
            parent[path[-1]] = new
        else:
            doc = new
        done.append(f"{op} {_short(new)} at {'.'.join(map(str, path)) or 'the root'}")
    return doc, "; ".join(done)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 24 else text[:21] + "..."


_TOKEN_RE = re.compile(rb'"(?:[^"\\]|\\.)*"|-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?')
"""A JSON string or number (strings are matched so that the digits inside them are not taken for numbers)."""


def _json_text(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    """Text-level JSON: a number replaced by NUMBER_TEXTS, or the document nested 100,000 arrays deep."""
    numbers = [m for m in _TOKEN_RE.finditer(data) if not m.group().startswith(b'"')]
    if not numbers or rng.random() < 0.2:
        return b"[" * 100_000 + data + b"]" * 100_000, "json: nested 100000 deep"
    m = rng.choice(numbers)
    text = rng.choice(NUMBER_TEXTS)
    return data[:m.start()] + text.encode() + data[m.end():], f"json: number {m.group().decode()} -> {_short(text)}"


def json_mutation(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    if rng.random() < 0.25:
        return _json_text(data, rng)
    doc, how = mutate_tree(json.loads(data), rng)
    return json.dumps(doc, allow_nan=True).encode(), f"json: {how}"


YAML_TEXTS = ("2020-13-45", "2001-12-14t21:59:43.10-05:00", "1" * 5000, "1e400", ".nan", "-.inf", "0x10", "0o17",
              "~", "&a [*a]", "!!python/object/apply:os.system [ls]", "!!binary x", "!!float abc", "'unterminated",
              "[" * 5000, "{a: 1, a: 2}", "? [a, b]", "yes", "!!set {a, b}")
"""What a YAML value is replaced by: implicit timestamps (an impossible date among them), numbers Python cannot
hold or read, aliases, tags a safe loader refuses or must construct, deep nesting."""


def yaml_mutation(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    import yaml

    if rng.random() < 0.3:
        lines = data.decode().splitlines()
        i = rng.randrange(len(lines))
        key = lines[i].split(":", 1)[0]
        text = rng.choice(YAML_TEXTS)
        lines[i] = f"{key}: {text}"
        return "\n".join(lines).encode(), f"yaml: {key} -> {_short(text)}"
    doc, how = mutate_tree(yaml.safe_load(data), rng)
    return yaml.safe_dump(doc).encode(), f"yaml: {how}"


# ----------------------------------------------------------------------------------------------- CSV
def csv_mutation(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    rows = list(csv.reader(io.StringIO(data.decode())))
    header, body = rows[0], rows[1:]
    op = rng.choice(("cell", "cell", "cell", "column", "drop column", "header", "repeat header", "extra cells",
                     "no rows", "blank lines"))
    c = rng.randrange(len(header))
    token = rng.choice(CSV_TOKENS)
    if op == "cell":
        rng.choice(body)[c] = token
    elif op == "column":
        for row in body:
            row[c] = token
    elif op == "drop column":
        rows = [[cell for j, cell in enumerate(row) if j != c] for row in rows]
    elif op == "header":
        header[c] = rng.choice(("", " label ", "Label", "start0", "\ufeffpair_id", "x"))
    elif op == "repeat header":
        header.append(header[c])
    elif op == "extra cells":
        rng.choice(body).extend([token] * rng.randint(1, 3))
    elif op == "no rows":
        rows = [header]
    else:
        rows = [row for r in rows for row in (r, [])]
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue().encode(), f"csv: {op} ({_short(token)} in column {c})"


# ----------------------------------------------------------------------------------------------- pool files
SAFETENSORS_DTYPES = ("f2", "f4", "f8", "i1", "i4", "i8", "u1", "u8", "b1")


def pool_mutation(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    """A pool file with other arrays or another header, written with a checksum that matches (or, one time in
    ten, the old one)."""
    arrays = dict(load_safetensors(data))
    meta = digest.metadata(data)
    text = meta[HEADER_KEY]
    op = rng.choice(("array", "array", "header", "header", "drop", "extra"))
    name = rng.choice(sorted(arrays))
    if op == "array":
        arrays[name], how = _array_mutation(arrays[name], rng, SAFETENSORS_DTYPES)
        how = f"{name} {how}"
    elif op == "header":
        mutated, how = json_mutation(text.encode(), rng)
        text = mutated.decode()
    elif op == "drop":
        del arrays[name]
        how = f"drop {name}"
    else:
        arrays[rng.choice(("weights", "label2"))] = arrays[name]
        how = "an unknown array"
    arrays = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
    if rng.random() < 0.1:
        out = save_safetensors(arrays, metadata={**meta, HEADER_KEY: text})
        return out, f"pool: {how}, old checksum"
    return digest.with_digest(lambda m: save_safetensors(arrays, metadata=m), {HEADER_KEY: text}), f"pool: {how}"


# ----------------------------------------------------------------------------------------------- HDF5
HDF5_DTYPES = ("f2", "f4", "f8", "i1", "i8", "u8", "b1", "S4")


def hdf5_mutation(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    """A D4RL-layout file rewritten with a field changed, dropped or made a group, a maze goal without next
    observations, or an odd file attribute."""
    fields: dict[str, np.ndarray] = {}
    with h5py.File(io.BytesIO(data), "r") as f:
        f.visititems(lambda name, obj: fields.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
        attrs = dict(f.attrs)
    groups: list[str] = []
    op = rng.choice(("field", "field", "field", "drop", "group", "maze", "attr"))
    name = rng.choice(sorted(fields))
    if op == "field":
        fields[name], how = _array_mutation(fields[name], rng, HDF5_DTYPES)
        how = f"{name} {how}"
    elif op == "drop":
        del fields[name]
        how = f"drop {name}"
    elif op == "group":
        del fields[name]
        groups.append(name)
        how = f"{name} is a group"
    elif op == "maze":
        del fields["next_observations"]
        fields["infos/goal"] = np.zeros((fields["observations"].shape[0], 2), np.float32)
        how = "a maze file (infos/goal, no next_observations)"
    else:
        key = rng.choice(("env_id", "task", "x"))
        attrs[key] = rng.choice(("null", "[1, 2", '{"a": NaN}', "[]", "[" * 100_000, "[" + "1" * 5000 + "]",
                                 np.array([1, 2]), np.array([b"a", b"b"]), 1e300, -1, "", np.float32("nan")))
        how = f"attribute {key} = {_short(attrs[key])}"
    image = io.BytesIO()
    with h5py.File(image, "w") as f:
        for path, arr in fields.items():
            f.create_dataset(path, data=arr)
        for path in groups:
            f.create_group(path)
        for key, value in attrs.items():
            f.attrs[key] = value
    return image.getvalue(), f"hdf5: {how}"


# ----------------------------------------------------------------------------------------------- pickles
PICKLE_DTYPES = ("f2", "f4", "f8", "i1", "u8", "b1", "c8", "O", "U3", "M8[s]")


def pickle_mutation(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    """The pickled array replaced by one of other values, dtype or shape, by a list, tuple, dict or ragged list
    of it, or by a scalar; pickled again at protocol 0 to 5."""
    arr = SafeUnpickler(io.BytesIO(data), "<seed>").load()
    op = rng.choice(("array", "array", "array", "container", "scalar"))
    obj: Any
    if op == "array":
        obj, how = _array_mutation(arr, rng, PICKLE_DTYPES)
    elif op == "container":
        shown = arr.tolist()
        obj = rng.choice((shown, tuple(shown), {"labels": arr}, [shown, shown[:-1]], [arr, arr], [shown] * 3))
        how = f"a {type(obj).__name__}"
    else:
        obj = rng.choice((arr.flat[0], int(arr.flat[0]), math.nan, "text", None, b"\x00" * 8))
        how = f"the scalar {_short(obj)}"
    protocol = rng.randint(0, pickle.HIGHEST_PROTOCOL)
    return pickle.dumps(obj, protocol=protocol), f"pickle: {how} (protocol {protocol})"


# ----------------------------------------------------------------------------------------------- the readers
@dataclass(frozen=True)
class Reader:
    """A reader and the valid input built for it: the files a round may mutate, each with its format's mutator,
    and `read(path of the mutated file)`."""

    files: dict[Path, Mutator]
    read: Callable[[Path], Any]
    isolated: bool = False
    """Run each read in a forked child with a time limit: the reader parses in C (HDF5), where a hostile file can
    hang or kill the process instead of raising."""


@dataclass
class Seeds:
    """The inputs every reader's seed is built from: a toy dataset as an HDF5 file, and a pool on it."""

    folder: Path
    dataset_path: Path = field(init=False)
    dataset: OfflineDataset = field(init=False)
    pool: PreferencePool = field(init=False)

    def __post_init__(self) -> None:
        self.dataset_path, self.dataset, self.pool = toy_dataset_and_pool(self.folder)


def _loaded(value: Any) -> Any:
    repr(value)  # what a notebook shows first
    return value


def csv_reader(seeds: Seeds, folder: Path) -> Reader:
    path = export_csv(seeds.pool, folder / "labels.csv")
    return Reader({path: csv_mutation}, lambda p: _loaded(import_csv(p, seeds.dataset)))


def pool_reader(seeds: Seeds, folder: Path) -> Reader:
    path = seeds.pool.save(folder / "labels.pool")
    return Reader({path: pool_mutation}, lambda p: _loaded(PreferencePool.load(p, seeds.dataset)))


def hdf5_reader(seeds: Seeds, folder: Path) -> Reader:
    path = save_hdf5(seeds.dataset, folder / "data.hdf5", compression=None)
    return Reader({path: hdf5_mutation}, lambda p: _loaded(load_dataset(p)), isolated=True)


def pickle_reader(seeds: Seeds, folder: Path) -> Reader:
    write_unirlhf(folder, seeds.dataset, n=30, segment_len=8, teacher=False)
    path = next(folder.glob("indices_1_*.pkl"))
    return Reader({path: pickle_mutation}, load_array)


def unirlhf_reader(seeds: Seeds, folder: Path) -> Reader:
    write_unirlhf(folder, seeds.dataset, n=30, segment_len=8, teacher=True)
    return Reader({p: pickle_mutation for p in sorted(folder.glob("*.pkl"))},
                  lambda _: _loaded(import_unirlhf(folder, seeds.dataset)))


def config_reader(seeds: Seeds, folder: Path) -> Reader:
    """`prefmoe run --config FILE`: the file's settings, then the config they make."""
    values = {"task": "button-press", "model": "prefmoe", "preset": "smoke", "pairs": 40, "flip_rate": 0.1,
              "experts": 2, "dataset": str(seeds.dataset_path), "reward_epochs": 1, "device": "cpu"}
    write_json(folder / "config.json", values)
    files: dict[Path, Mutator] = {folder / "config.json": json_mutation}
    try:
        import yaml
    except ImportError:  # YAML configs need the optional pyyaml
        pass
    else:
        (folder / "config.yaml").write_text(yaml.safe_dump(values))
        files[folder / "config.yaml"] = yaml_mutation
    return Reader(files, lambda p: PipelineConfig(**PipelineConfig.values_from_file(p)))


def spec_reader(seeds: Seeds, folder: Path) -> Reader:
    """`prefmoe bench --spec FILE`: the spec and the cells it resolves to."""
    spec = {k: v for k, v in tiny_spec(seeds.dataset_path, seeds=[0, 1]).to_json().items() if k in SPEC_KEYS}
    write_json(folder / "spec.json", {**spec, "vary": "flip_rate"})
    return Reader({folder / "spec.json": json_mutation}, lambda p: resolve_cells(load_spec(p)))


def report_reader(seeds: Seeds, folder: Path) -> Reader:
    """`prefmoe report DIR --no-plots` on a sweep folder, one of its records or its spec.json mutated: a Table 1
    sweep, a router sweep (routing diagnostics, expert load per type) and an annotator sweep (memberships, types,
    relabeling rewards). On the router sweep the routing figure is built too (not drawn: drawing and saving every
    figure would cost seconds a round)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    roots = [write_table_sweep(folder / "table"), write_router_sweep(folder / "router"),
             write_annotator_sweep(folder / "annotator", typed=True)]

    def read(path: Path) -> None:
        root = next(r for r in roots if path.is_relative_to(r))
        write_report(root, folder / "report", plots=False)
        if root == roots[1]:
            plt.close(plot_routing(load_sweep(root)))

    return Reader({p: json_mutation for root in roots for p in sorted(root.rglob("*.json"))}, read)


def reward_config_reader(seeds: Seeds, folder: Path) -> Reader:
    """load_reward_model on a one-epoch MR run whose config.json is mutated."""
    run = folder / "reward"
    train_reward_model(seeds.dataset, seeds.pool, model="mr", preset="smoke", out=run, device="cpu",
                       train_overrides={"epochs": 1})
    return Reader({run / "config.json": json_mutation}, lambda _: load_reward_model(run))


READERS: dict[str, Callable[[Seeds, Path], Reader]] = {
    "csv": csv_reader, "pool": pool_reader, "hdf5": hdf5_reader, "pickle": pickle_reader, "unirlhf": unirlhf_reader,
    "config": config_reader, "spec": spec_reader, "report": report_reader, "reward_config": reward_config_reader,
}


# ----------------------------------------------------------------------------------------------- the loop
@dataclass
class Tally:
    iterations: int = 0
    accepted: int = 0
    refused: int = 0
    crashed: int = 0
    seconds: float = 0.0
    crashes: list[str] = field(default_factory=list)


def mutate(data: bytes, rng: random.Random, structured: Mutator) -> tuple[bytes, str]:
    """Half the rounds byte-level, half the format's own (every round starts from the valid seed)."""
    if rng.random() < 0.5:
        return rng.choice(BYTE_MUTATORS)(data, rng)
    return structured(data, rng)


def read_once(read: Callable[[Path], Any], target: Path, tracebacks: bool = False) -> tuple[str, str]:
    """(outcome, what crashed) of one call of a reader: accepted, refused (PrefMoEError) or crashed."""
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            read(target)
    except PrefMoEError:
        return "refused", ""
    except Exception as exc:  # the contract: nothing but PrefMoEError escapes a reader
        crash = f"{type(exc).__name__}: {first_line(exc)}"
        return "crashed", crash + ("\n" + traceback.format_exc() if tracebacks else "")
    return "accepted", ""


def read_in_child(read: Callable[[Path], Any], target: Path, tracebacks: bool, timeout: float) -> tuple[str, str]:
    """`read_once` in a forked child: a reader that parses in C (HDF5) can hang or kill the process on a hostile
    file, and both are crashes too."""
    answer_fd, child_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: answer through the pipe, then leave without running the parent's cleanup
        try:
            os.close(answer_fd)
            torch.set_num_threads(1)
            with os.fdopen(child_fd, "w") as out:
                json.dump(read_once(read, target, tracebacks), out)
        finally:
            os._exit(0)
    os.close(child_fd)
    with os.fdopen(answer_fd) as answer:
        if not select.select([answer], [], [], timeout)[0]:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return "crashed", f"hung: no answer after {timeout:g} s"
        text = answer.read()
    status = os.waitpid(pid, 0)[1]
    if not text:
        died = (f"signal {signal.Signals(os.WTERMSIG(status)).name}" if os.WIFSIGNALED(status)
                else f"exit status {os.waitstatus_to_exitcode(status)}")
        return "crashed", f"the reader died ({died})"
    outcome, crash = json.loads(text)
    return outcome, crash


def fuzz_reader(name: str, reader: Reader, iterations: int, seed: int, keep: Path | None = None,
                log: Callable[[str], None] = print, tracebacks: bool = False, timeout: float = 10.0,
                first: int = 0) -> Tally:
    tally = Tally()
    start = time.perf_counter()
    files = sorted(reader.files)
    originals = {path: path.read_bytes() for path in files}  # every round restores its file to these
    for i in range(first, first + iterations):
        rng = random.Random(f"{seed}:{name}:{i}")
        target = rng.choice(files)
        original = originals[target]
        mutated, how = mutate(original, rng, reader.files[target])
        target.write_bytes(mutated)
        try:
            if reader.isolated:
                outcome, crash = read_in_child(reader.read, target, tracebacks, timeout)
            else:
                outcome, crash = read_once(reader.read, target, tracebacks)
            if outcome != "crashed" and (not target.exists() or target.read_bytes() != mutated):
                outcome, crash = "crashed", "the reader changed the file it read"
        finally:
            target.write_bytes(original)
        tally.iterations += 1
        setattr(tally, outcome, getattr(tally, outcome) + 1)
        if outcome == "crashed":
            line = f"{name} iteration {i} ({target.name}, {how}): {crash}"
            tally.crashes.append(line)
            log(f"CRASH {line}")
            if keep is not None:
                keep.mkdir(parents=True, exist_ok=True)
                (keep / f"{name}-{i:05d}-{target.name}").write_bytes(mutated)
    tally.seconds = time.perf_counter() - start
    return tally


def fuzz(readers: Sequence[str], iterations: int, seed: int = 0, keep: Path | None = None,
         log: Callable[[str], None] = print, tracebacks: bool = False, timeout: float = 10.0, first: int = 0
         ) -> dict[str, Tally]:
    """Build each reader's seed in a temporary folder and fuzz it from round `first` on; {reader: Tally}.

    The folder is the working directory meanwhile and every path is relative to it, so that no seed file holds the
    folder's random name: the same seed gives the same rounds on every run."""
    unknown = sorted(set(readers) - set(READERS))
    if unknown:
        raise PrefMoEError(f"unknown reader(s) {', '.join(unknown)} (choose from {', '.join(READERS)})")
    keep = keep.resolve() if keep is not None else None
    with tempfile.TemporaryDirectory(prefix="fuzz-readers-") as tmp, contextlib.chdir(tmp):
        seeds = Seeds(Path())
        tallies = {}
        for name in readers:
            folder = Path(name)
            folder.mkdir()
            tallies[name] = fuzz_reader(name, READERS[name](seeds, folder), iterations, seed, keep, log,
                                        tracebacks, timeout, first)
    return tallies


def table(tallies: dict[str, Tally]) -> str:
    lines = [f"{'reader':<14}{'iterations':>11}{'accepted':>10}{'refused':>9}{'crashed':>9}{'seconds':>9}"]
    for name, t in tallies.items():
        lines.append(f"{name:<14}{t.iterations:>11}{t.accepted:>10}{t.refused:>9}{t.crashed:>9}{t.seconds:>9.1f}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=300, help="rounds per reader")
    parser.add_argument("--first", type=int, default=0,
                        help="the first round (with --iterations 1: replay one round, e.g. a crash's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--readers", nargs="+", default=list(READERS), choices=list(READERS))
    parser.add_argument("--keep", type=Path, default=None, help="save each crashing input in this folder")
    parser.add_argument("--traceback", action="store_true", help="print each crash's traceback")
    parser.add_argument("--timeout", type=float, default=10.0,
                        help="seconds the HDF5 reader (run in a child process) may take before it counts as hung")
    parser.add_argument("--json", action="store_true", help="print the tallies as JSON instead of the table")
    parser.add_argument("--memory-gb", type=float, default=8.0,
                        help="address-space limit of this process: a mutated size that asks for more fails here "
                             "instead of swapping the machine out")
    args = parser.parse_args()
    torch.set_num_threads(1)
    hard = resource.getrlimit(resource.RLIMIT_AS)[1]
    limit = int(args.memory_gb * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (limit if hard == resource.RLIM_INFINITY else min(limit, hard), hard))
    log = (lambda line: print(line, file=sys.stderr)) if args.json else print
    tallies = fuzz(args.readers, args.iterations, args.seed, args.keep, log, args.traceback, args.timeout,
                   args.first)
    if args.json:
        print(json_text({"seed": args.seed, "first": args.first, "iterations": args.iterations,
                         "readers": {k: asdict(t) for k, t in tallies.items()}}))
    else:
        print(table(tallies))
    sys.exit(1 if any(t.crashed for t in tallies.values()) else 0)


if __name__ == "__main__":
    main()
