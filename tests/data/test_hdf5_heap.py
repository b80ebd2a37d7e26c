"""The global-heap pre-check (prefmoe.data.hdf5_heap): the corrupt collections libhdf5 would loop on forever are
refused with a one-line error before h5py opens the file; files h5py writes (both superblock layouts, many and
large collections, stray signatures in array data) pass."""

from __future__ import annotations

import os
import struct
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from prefmoe.data import hdf5_heap
from prefmoe.data.hdf5 import load_hdf5, save_hdf5
from prefmoe.data.hdf5_heap import check_global_heaps
from prefmoe.errors import PrefMoEError
from tests.conftest import make_dataset

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def written(tmp_path: Path) -> Path:
    """A small dataset file; its string attribute (env_id) lives in a global heap collection."""
    return save_hdf5(make_dataset(n_episodes=2, length=10), tmp_path / "data.hdf5", compression=None)


def _objects(data: bytes) -> tuple[int, list[tuple[int, int, int]]]:
    """(collection offset, [(object offset, index, size)]) of the file's one collection, walked to object 0."""
    start = data.index(b"GCOL")
    assert data.find(b"GCOL", start + 1) == -1
    objects, p = [], start + 16
    while True:
        index, size = struct.unpack_from("<H", data, p)[0], struct.unpack_from("<Q", data, p + 8)[0]
        objects.append((p, index, size))
        if index == 0:
            return start, objects
        p += 16 + (size + 7) // 8 * 8


def _patched(path: Path, at: int, value: int, fmt: str = "<Q") -> Path:
    data = bytearray(path.read_bytes())
    struct.pack_into(fmt, data, at, value)
    out = path.with_name("patched.hdf5")
    out.write_bytes(bytes(data))
    return out


def test_a_written_file_passes_and_loads(written: Path) -> None:
    start, objects = _objects(written.read_bytes())
    assert objects[-1][1] == 0 and len(objects) >= 2  # the env_id string, then the free space
    check_global_heaps(written)
    assert load_hdf5(written).metadata["env_id"] == "Toy-v0"


def test_free_space_of_size_zero_is_refused_before_libhdf5_loops(written: Path) -> None:
    _, objects = _objects(written.read_bytes())
    free_at = objects[-1][0]
    bad = _patched(written, free_at + 8, 0)
    with pytest.raises(PrefMoEError, match=rf"patched.hdf5: corrupt HDF5 global heap collection .* object 0 at "
                                           rf"byte {free_at} has size 0, so reading it would never advance"):
        check_global_heaps(bad)
    # the loader refuses it too; a child process with a time limit, so that a loader which reached libhdf5's loop
    # fails this test instead of hanging the suite
    code = ("import sys\nfrom prefmoe.data.hdf5 import load_hdf5\nfrom prefmoe.errors import PrefMoEError\n"
            "try:\n    load_hdf5(sys.argv[1])\nexcept PrefMoEError as exc:\n    print(exc)\n    sys.exit(2)\n")
    done = subprocess.run([sys.executable, "-c", code, str(bad)], capture_output=True, text=True, timeout=120,
                          cwd=ROOT, env={"PYTHONPATH": str(ROOT / "src"), "OMP_NUM_THREADS": "1"})
    assert done.returncode == 2 and "would never advance" in done.stdout, done.stderr


def test_an_object_past_the_collection_end_is_refused(written: Path) -> None:
    _, objects = _objects(written.read_bytes())
    first_at = objects[0][0]
    for size in (10**6, 2**64 - 16):  # past the end; 16 + 2**64 - 16 wraps libhdf5's step to 0
        bad = _patched(written, first_at + 8, size)
        with pytest.raises(PrefMoEError, match=f"object 1 at byte {first_at} has size {size}"):
            check_global_heaps(bad)
    # rounding 2**64 - 1 up to 8 bytes wraps to 0: libhdf5 steps over the header alone and reads the string's
    # bytes as the next object, which here gives object 0 of size 0
    with pytest.raises(PrefMoEError, match="would never advance"):
        check_global_heaps(_patched(written, first_at + 8, 2**64 - 1))


def test_a_collection_past_the_end_of_the_file_is_left_to_libhdf5(written: Path) -> None:
    start, _ = _objects(written.read_bytes())
    bad = _patched(written, start + 8, written.stat().st_size * 4)
    check_global_heaps(bad)  # libhdf5 refuses to read it ("len exceeds EOA"): no walk, so no loop to prevent
    with pytest.raises(PrefMoEError, match="not a readable HDF5 file"):
        load_hdf5(bad)


def test_a_tail_too_small_for_an_object_header_is_free_space(written: Path) -> None:
    start, objects = _objects(written.read_bytes())
    check_global_heaps(_patched(written, start + 8, objects[-1][0] + 8 - start))  # 8 bytes left after object 1


def test_the_walks_share_a_step_budget() -> None:
    # a collection of 64 objects (index 1, size 0: 16 bytes each); a budget of 10 steps is spent before its end
    body = b"GCOL\x01\x00\x00\x00" + struct.pack("<Q", 16 + 64 * 16) + struct.pack("<HHIQ", 1, 1, 0, 0) * 64
    assert hdf5_heap._walk(body, 0, 8, [64]) is None
    assert "overlap" in hdf5_heap._walk(body, 0, 8, [10])


def test_a_size_of_lengths_libhdf5_cannot_decode_is_refused(written: Path) -> None:
    assert written.read_bytes()[8] == 0 and written.read_bytes()[14] == 8  # superblock version 0, lengths of 8
    with pytest.raises(PrefMoEError, match="size of lengths is 16 bytes"):
        check_global_heaps(_patched(written, 14, 16, "<B"))


def test_a_stray_signature_in_array_data_passes(tmp_path: Path) -> None:
    data = make_dataset(n_episodes=2, length=10)
    stray = b"GCOL\x01" + bytes(range(200, 216)) + b"GCOL\x01\x00\x00\x00" + bytes(8)  # sizes: huge, 0
    data.infos["blob"] = np.frombuffer(stray.ljust(len(data) * 8, b"\x00"), np.uint8).reshape(len(data), 8).copy()
    path = save_hdf5(data, tmp_path / "stray.hdf5", compression=None)
    assert path.read_bytes().count(b"GCOL\x01") == 3  # the real collection and the two in the array
    check_global_heaps(path)
    assert load_hdf5(path).infos["blob"].tobytes().startswith(b"GCOL")


def test_files_h5py_writes_with_the_newest_layout_and_many_collections_pass(tmp_path: Path) -> None:
    path = tmp_path / "latest.hdf5"
    with h5py.File(path, "w", libver="latest") as f:  # superblock version 3: size of lengths at byte 10
        f.create_dataset("x", data=np.arange(50_000, dtype=np.float32), compression="gzip")
        for i in range(40):
            f.create_dataset(f"s{i}", data=np.array([f"string {i} " * (1 + 50 * i)] * 30, dtype=object),
                             dtype=h5py.string_dtype())
        f.attrs["long"] = "y" * 100_000  # a collection larger than 4096 bytes
    raw = path.read_bytes()
    assert raw[8] == 3 and raw.count(b"GCOL\x01") >= 5
    check_global_heaps(path)
    with h5py.File(path, "r") as f:
        assert len(f.attrs["long"]) == 100_000


def test_a_fifo_is_refused_without_opening_it(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe.hdf5"
    os.mkfifo(fifo)
    with pytest.raises(PrefMoEError, match="pipe.hdf5: not a regular file"):
        check_global_heaps(fifo)


def test_another_version_byte_is_not_a_collection_libhdf5_would_walk(written: Path) -> None:
    start, objects = _objects(written.read_bytes())
    bad = _patched(_patched(written, objects[-1][0] + 8, 0), start + 4, 2, "<B")
    check_global_heaps(bad)  # libhdf5 refuses the version itself (h5py raises), so there is no loop to prevent


@pytest.mark.parametrize("content", [b"", b"not an hdf5 file at all", b"GCOL\x01"])
def test_files_without_a_superblock_pass_to_h5py(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "x.hdf5"
    path.write_bytes(content)
    check_global_heaps(path)
    with pytest.raises(PrefMoEError, match="not a readable HDF5 file"):
        load_hdf5(path)
