"""A pre-check of an HDF5 file's global heap collections, for the inputs on which libhdf5 never returns.

HDF5 keeps variable-length data (vlen strings in attributes, as D4RL files and ours carry) in global heap
collections: blocks that start with the signature `GCOL`, a version byte (1), three reserved bytes and the
collection's size, followed by objects, each with a 2-byte index, a 2-byte reference count, 4 reserved bytes and
its size. libhdf5 walks a collection object by object when it first reads one, stepping by each object's header
plus its size rounded up to 8 bytes; object 0, the free space, steps by its size alone. An object 0 of size 0
makes that step 0, and libhdf5 (2.0.0, through h5py 3.16.0) loops forever inside `h5py.File`'s attribute reads;
a size near 2**64 wraps the step around to 0 or backwards. A time limit cannot stop a C loop in the same process,
so readers call `check_global_heaps` before opening a file. It finds every byte run a collection could start at
(the signature and version libhdf5 checks) whose size fits in the file (libhdf5 refuses a larger one itself: "len
exceeds EOA"), walks it the way libhdf5 does, and refuses a file where a step would not land inside the collection
(0, or past its end: libhdf5's writer tiles a collection exactly, so no readable file has such a step). A stray
`GCOL` run inside array data is walked too and almost never fits. The walks share a budget of one step per 8
bytes of the file (a real step covers at least 10 bytes and real collections do not overlap), so fakes crafted to
overlap cannot make the check slow: past the budget the file is refused, the one valid file this can refuse being
one whose array data was built to look like nested collections.
The file is read through a memory map; one truncated by another process during the check can still end it with
SIGBUS, as it can h5py.
"""

from __future__ import annotations

import mmap
import os
import stat
from pathlib import Path

from prefmoe.errors import PrefMoEError

SIGNATURE = b"\x89HDF\r\n\x1a\n"
GCOL = b"GCOL"
GCOL_VERSION = 1
LENGTH_SIZES = (2, 4, 8)
"""The "size of lengths" libhdf5's decoder reads (its superblock also allows 16 and 32, which it cannot decode)."""
_WORD = 2**64  # libhdf5's size_t and pointer arithmetic


def _align8(n: int) -> int:
    return (n + 7) // 8 * 8 % _WORD


def _length_size(view: mmap.mmap) -> int | None:
    """The superblock's "size of lengths" in bytes, or None when no superblock is found (h5py then refuses)."""
    offset = 0
    while offset + 16 <= len(view):
        if view[offset : offset + 8] == SIGNATURE:
            version = view[offset + 8]
            return view[offset + 14] if version in (0, 1) else view[offset + 10]
        offset = 512 if offset == 0 else offset * 2  # libhdf5 looks at 0, 512, 1024, 2048, ...
    return None


def _decode(view: mmap.mmap, at: int, size: int) -> int:
    """The little-endian unsigned integer of `size` bytes at `at`."""
    return int.from_bytes(view[at : at + size], "little")


def _walk(view: mmap.mmap, start: int, lengths: int, budget: list[int]) -> str | None:
    """The problem libhdf5 would loop on in the collection at `start`, or None; each step spends one of
    `budget[0]`."""
    end = start + _decode(view, start + 8, lengths)
    if end > len(view):
        return None  # libhdf5 refuses to read a collection that runs past the end of the file
    header = 2 + 2 + 4 + lengths
    p = start + _align8(4 + 1 + 3 + lengths)
    while p < end:
        if p + header > end:
            return None  # the tail is free space too small for a header; libhdf5 steps to the end
        budget[0] -= 1
        if budget[0] < 0:
            return "its collections overlap (more objects than the file has room for)"
        index = _decode(view, p, 2)
        obj_size = _decode(view, p + 8, lengths)
        need = (header + _align8(obj_size)) % _WORD if index > 0 else obj_size
        if need == 0:
            return f"object {index} at byte {p} has size {obj_size}, so reading it would never advance"
        if p + need > end:
            # libhdf5 would step past the collection (or, for a size near 2**64, wrap its pointer around)
            return f"object {index} at byte {p} has size {obj_size}, past the collection's end at byte {end}"
        p += need
    return None


def check_global_heaps(path: str | os.PathLike[str]) -> None:
    """Raise PrefMoEError (naming the file, the collection and the object) if libhdf5 would hang on `path`'s
    global heap; a file without a superblock or without collections passes (h5py judges the rest)."""
    path = Path(path)
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):  # before opening: opening a FIFO would block
            raise PrefMoEError(f"{path}: not a regular file")
        with open(path, "rb", buffering=0) as fh:
            if os.fstat(fh.fileno()).st_size == 0:
                return
            with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as view:
                _check(view, path)
    except (OSError, ValueError) as exc:  # ValueError: mmap of a file emptied since the fstat
        raise PrefMoEError(f"{path}: cannot read the file ({getattr(exc, 'strerror', None) or exc})") from None


def _check(view: mmap.mmap, path: Path) -> None:
    lengths = _length_size(view)
    if lengths is None:
        return
    budget = [len(view) // 8 + 1]
    at = view.find(GCOL)
    while at >= 0:
        if at + 8 <= len(view) and view[at + 4] == GCOL_VERSION:
            if lengths not in LENGTH_SIZES:
                raise PrefMoEError(f"{path}: the superblock's size of lengths is {lengths} bytes, which libhdf5 "
                                   f"cannot decode in the global heap at byte {at}")
            problem = _walk(view, at, lengths, budget)
            if problem is not None:
                raise PrefMoEError(f"{path}: corrupt HDF5 global heap collection at byte {at}: {problem}")
        at = view.find(GCOL, at + 1)
