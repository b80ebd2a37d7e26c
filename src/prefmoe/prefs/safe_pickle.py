"""An unpickler that rebuilds numpy arrays and nothing else.

A pickle names the callables it wants run (GLOBAL / STACK_GLOBAL opcodes); `find_class` is the one place they are
resolved, so admitting only what numpy's own array pickles reference makes loading a hostile file harmless.
The names below are exactly those that numpy 1.x and 2.x pickles of plain (non-object) arrays, dtypes and
scalars reference under protocols 0-5 (checked with a recording Unpickler over int/float/bool/str arrays).
"""

from __future__ import annotations

import io
import os
import pickle
from pathlib import Path
from typing import Any

import numpy as np
from numpy._core import multiarray, numeric

from prefmoe.errors import PrefMoEError


def _latin1_encode(text: str, encoding: str = "latin1", errors: str = "strict") -> bytes:
    """Protocols 0-2 write bytes as `_codecs.encode(str, 'latin1')`; no other codec is admitted."""
    if encoding not in ("latin1", "latin-1") or not isinstance(text, str):
        raise pickle.UnpicklingError(f"refused _codecs.encode with encoding {encoding!r}")
    return text.encode("latin1", errors)


_ALLOWED: dict[tuple[str, str], Any] = {
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    ("numpy._core.multiarray", "_reconstruct"): multiarray._reconstruct,
    ("numpy.core.multiarray", "_reconstruct"): multiarray._reconstruct,  # numpy 1.x pickles
    ("numpy._core.multiarray", "scalar"): multiarray.scalar,
    ("numpy.core.multiarray", "scalar"): multiarray.scalar,
    ("numpy._core.numeric", "_frombuffer"): numeric._frombuffer,  # protocol 5
    ("numpy.core.numeric", "_frombuffer"): numeric._frombuffer,
    ("_codecs", "encode"): _latin1_encode,
}


class SafeUnpickler(pickle.Unpickler):
    """`SafeUnpickler(file, name).load()`: like pickle's, but any global outside numpy's array machinery is
    refused with PrefMoEError "NAME: refused to unpickle GLOBAL mod.attr (only numpy arrays are allowed)"."""

    def __init__(self, file: io.BufferedIOBase, name: str = "<pickle>") -> None:
        super().__init__(file)
        self.name = name

    def find_class(self, module: str, name: str) -> Any:
        found = _ALLOWED.get((module, name))
        if found is None:
            raise PrefMoEError(f"{self.name}: refused to unpickle GLOBAL {module}.{name} "
                               "(only numpy arrays are allowed)")
        return found

    def persistent_load(self, pid: Any) -> Any:
        raise PrefMoEError(f"{self.name}: refused to unpickle a persistent id (only numpy arrays are allowed)")


def load_array(path: str | os.PathLike[str]) -> np.ndarray:
    """The numpy array pickled in `path`; anything else (or an object-dtype array) raises PrefMoEError."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            obj = SafeUnpickler(f, str(path)).load()
    except PrefMoEError:
        raise
    except FileNotFoundError:
        raise PrefMoEError(f"{path}: no such file") from None
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError, OSError,
            MemoryError) as exc:
        raise PrefMoEError(f"{path}: not a readable pickle of a numpy array ({type(exc).__name__}: {exc})") from None
    if isinstance(obj, list | tuple):  # some label files store a list of numbers
        try:
            obj = np.asarray(obj)
        except ValueError as exc:
            raise PrefMoEError(f"{path}: the pickled list is not a rectangular array ({exc})") from None
    if not isinstance(obj, np.ndarray):
        raise PrefMoEError(f"{path}: holds a {type(obj).__name__}, expected a numpy array")
    if obj.dtype.hasobject:
        raise PrefMoEError(f"{path}: holds an object-dtype array, expected numbers")
    return obj
