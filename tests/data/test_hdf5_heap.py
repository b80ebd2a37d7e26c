"""The global-heap pre-check (prefmoe.data.hdf5_heap): the corrupt collections libhdf5 would loop on forever are
refused with a one-line error before h5py opens the file; every file h5py writes passes."""

from __future__ import annotations

import struct
import subprocess
import sys
from pathlib import Path

import pytest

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


def test_a_collection_past_the_end_of_the_file_is_refused(written: Path) -> None:
    start, _ = _objects(written.read_bytes())
    size = written.stat().st_size
    bad = _patched(written, start + 8, size * 4)  # libhdf5 reads the missing bytes as zeros: object 0 of size 0
    with pytest.raises(PrefMoEError, match=f"at byte {size}|past the collection"):
        check_global_heaps(bad)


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
