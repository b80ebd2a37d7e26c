"""Read numpy arrays out of a pickle without running it.

A pickle is a little program: GLOBAL names a callable, REDUCE calls it, BUILD hands an object its state. Even a
restricted `pickle.Unpickler` runs those calls, and numpy's own callables are not safe on hostile arguments (a BUILD
that clears an object dtype's flags followed by `ndarray(shape, dtype, buffer)` corrupts memory). So nothing here
calls what a file names. `pickletools.genops` splits the stream into opcodes and this module interprets them
itself, accepting exactly what numpy (1.x and 2.x) and Python write for numeric arrays under protocols 0-5:

    _reconstruct(ndarray, (0,), b'b') + BUILD (1, shape, dtype, is_fortran, raw bytes)    protocols 0-4
    _frombuffer(raw bytes, dtype, shape, order)                                           protocol 5
    scalar(dtype, raw bytes)                                                              numpy scalars
    dtype(typestr, False, True) + BUILD (3, byteorder, None, None, None, -1, -1, 0)       the dtype of each

with `typestr` one of bool, int8-64, uint8-64, float16/32/64, and the raw bytes given by BINBYTES, BYTEARRAY8,
`_codecs.encode(text, 'latin1')` or `bytes()` (protocols 0-2 write bytes that way). Around them: the plain containers
and values Uni-RLHF files may hold (lists, tuples, dicts, numbers, strings, None). An array is built with
`np.frombuffer` once its byte count equals prod(shape) x itemsize, and copied. Anything else (another global, a
call on anything else, INST/OBJ/NEWOBJ, persistent ids, extension codes, out-of-band buffers, sets, an object,
structured or unlisted dtype, a wrong byte count) raises one PrefMoEError line naming the file.
"""

from __future__ import annotations

import io
import math
import os
import pickletools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from prefmoe.errors import PrefMoEError

HIGHEST_PROTOCOL = 5
MAX_DEPTH = 64  # nesting of containers in a result (numpy's own limit on dimensions)
NUMERIC_TYPESTRS = ("b1", "i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8", "f2", "f4", "f8")
_BYTE_ORDERS = ("<", ">", "|", "=")
_NUMPY_MODULES = ("numpy.core", "numpy._core")  # numpy 1.x pickles, numpy 2.x pickles

# The globals a numpy pickle names, and what each may be used for.
_RECONSTRUCT, _NDARRAY, _DTYPE, _SCALAR, _FROMBUFFER, _ENCODE, _BYTES = (
    "_reconstruct", "ndarray", "dtype", "scalar", "_frombuffer", "encode", "bytes")
_GLOBALS: dict[tuple[str, str], str] = {
    ("numpy", "ndarray"): _NDARRAY,
    ("numpy", "dtype"): _DTYPE,
    **{(f"{m}.multiarray", "_reconstruct"): _RECONSTRUCT for m in _NUMPY_MODULES},
    **{(f"{m}.multiarray", "scalar"): _SCALAR for m in _NUMPY_MODULES},
    **{(f"{m}.numeric", "_frombuffer"): _FROMBUFFER for m in _NUMPY_MODULES},
    ("_codecs", "encode"): _ENCODE,
    ("builtins", "bytes"): _BYTES,
    ("__builtin__", "bytes"): _BYTES,  # protocols 0-2 name Python 2's module
}

_VALUE_OPS = frozenset({
    "INT", "BININT", "BININT1", "BININT2", "LONG", "LONG1", "LONG4", "FLOAT", "BINFLOAT",
    "STRING", "BINSTRING", "SHORT_BINSTRING", "UNICODE", "SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8",
    "BINBYTES", "SHORT_BINBYTES", "BINBYTES8", "BYTEARRAY8",
})
_CONSTANTS = {"NONE": None, "NEWTRUE": True, "NEWFALSE": False}
_LEAVES = (bool, int, float, str, bytes, type(None), np.ndarray, np.generic)
_KEYS = (bool, int, float, str, bytes, type(None))


class _Refused(Exception):
    """A stream numpy would not write; the message says what and where."""


@dataclass(frozen=True)
class _Global:
    """A name the stream asked for (never resolved to a Python object)."""

    kind: str
    shown: str


@dataclass
class _Pending:
    """A dtype or array made by REDUCE, complete once BUILD gives its state (both are memoized before that)."""

    kind: str  # "dtype" or "array"
    typestr: str = ""
    value: Any = None


class SafeUnpickler:
    """`SafeUnpickler(file, name).load()`: the value pickled in `file`, if it is made of numeric numpy arrays,
    numbers, strings and plain containers; anything else raises PrefMoEError naming `name`. Runs no code."""

    def __init__(self, file: io.BufferedIOBase, name: str = "<pickle>") -> None:
        self.file = file
        self.name = name

    def load(self) -> Any:
        data = self.file.read()
        try:
            return _check_result(_interpret(data))
        except _Refused as exc:
            raise PrefMoEError(f"{self.name}: {exc}") from None
        except (ValueError, EOFError, OverflowError) as exc:  # genops: truncated, an unknown opcode, a bad argument
            raise PrefMoEError(f"{self.name}: not a readable pickle of a numpy array "
                               f"({type(exc).__name__}: {_clip(str(exc))})") from None


def load_array(path: str | os.PathLike[str]) -> np.ndarray:
    """The numeric numpy array pickled in `path` (a pickled list of numbers counts); anything else raises
    PrefMoEError naming the file."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            obj = SafeUnpickler(f, str(path)).load()
            size = path.stat().st_size
    except FileNotFoundError:
        raise PrefMoEError(f"{path}: no such file") from None
    except OSError as exc:
        raise PrefMoEError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    if isinstance(obj, list | tuple):  # some label files store a list of numbers
        if _leaf_count(obj) > size:
            raise PrefMoEError(f"{path}: the pickled list repeats shared sublists; expected a list of numbers")
        try:
            obj = np.asarray(obj)
        except (ValueError, TypeError) as exc:
            raise PrefMoEError(f"{path}: the pickled list is not a rectangular array ({_clip(str(exc))})") from None
    if not isinstance(obj, np.ndarray):
        raise PrefMoEError(f"{path}: holds a {type(obj).__name__}, expected a numpy array")
    if obj.dtype.kind not in "biuf":
        raise PrefMoEError(f"{path}: holds an array of {obj.dtype} values, expected numbers")
    return obj


# ---------------------------------------------------------------------------------------------- the interpreter
def _interpret(data: bytes) -> Any:
    stack: list[Any] = []
    marks: list[int] = []
    memo: dict[int, Any] = {}

    def pop() -> Any:
        if len(stack) <= (marks[-1] if marks else 0):
            raise _Refused(f"not a readable pickle of a numpy array (opcode {name} at byte {pos} on an empty stack)")
        return stack.pop()

    def pop_mark() -> list[Any]:
        if not marks:
            raise _Refused(f"not a readable pickle of a numpy array (opcode {name} at byte {pos} without a MARK)")
        start = marks.pop()
        items = stack[start:]
        del stack[start:]
        return items

    def top(kind: type) -> Any:
        if len(stack) <= (marks[-1] if marks else 0) or type(stack[-1]) is not kind:
            raise _Refused(f"not a readable pickle of a numpy array (opcode {name} at byte {pos} needs a "
                           f"{kind.__name__} below it)")
        return stack[-1]

    for op, arg, pos in pickletools.genops(io.BytesIO(data)):
        name = op.name
        if name in _VALUE_OPS:
            stack.append(bytes(arg) if isinstance(arg, bytearray) else arg)
        elif name in _CONSTANTS:
            stack.append(_CONSTANTS[name])
        elif name == "PROTO":
            if not 0 <= arg <= HIGHEST_PROTOCOL:
                raise _Refused(f"not a readable pickle of a numpy array (protocol {arg})")
        elif name == "FRAME":
            continue
        elif name == "MARK":
            marks.append(len(stack))
        elif name == "EMPTY_LIST":
            stack.append([])
        elif name == "EMPTY_DICT":
            stack.append({})
        elif name == "EMPTY_TUPLE":
            stack.append(())
        elif name == "LIST":
            stack.append([_take(v) for v in pop_mark()])
        elif name == "TUPLE":
            stack.append(tuple(_take(v) for v in pop_mark()))
        elif name in ("TUPLE1", "TUPLE2", "TUPLE3"):
            n = int(name[-1])
            items = [pop() for _ in range(n)][::-1]
            stack.append(tuple(_take(v) for v in items))
        elif name == "DICT":
            items = pop_mark()
            stack.append(_dict_from(items))
        elif name == "APPEND":
            value = _take(pop())
            top(list).append(value)
        elif name == "APPENDS":
            items = [_take(v) for v in pop_mark()]
            top(list).extend(items)
        elif name == "SETITEM":
            value, key = _take(pop()), _take(pop())
            top(dict).update(_dict_from([key, value]))
        elif name == "SETITEMS":
            items = pop_mark()
            top(dict).update(_dict_from(items))
        elif name == "POP":
            if len(stack) > (marks[-1] if marks else 0):
                stack.pop()
            else:
                pop_mark()
        elif name == "POP_MARK":
            pop_mark()
        elif name == "DUP":
            value = pop()
            stack.extend((value, value))
        elif name in ("PUT", "BINPUT", "LONG_BINPUT"):
            value = pop()
            memo[arg] = value
            stack.append(value)
        elif name == "MEMOIZE":
            value = pop()
            memo[len(memo)] = value
            stack.append(value)
        elif name in ("GET", "BINGET", "LONG_BINGET"):
            if arg not in memo:
                raise _Refused(f"not a readable pickle of a numpy array (byte {pos} recalls memo {arg}, "
                               "never stored)")
            stack.append(memo[arg])
        elif name == "GLOBAL":
            module, _, attr = arg.partition(" ")
            stack.append(_global(module, attr))
        elif name == "STACK_GLOBAL":
            attr, module = pop(), pop()
            if not isinstance(module, str) or not isinstance(attr, str):
                raise _Refused("not a readable pickle of a numpy array (STACK_GLOBAL of non-strings)")
            stack.append(_global(module, attr))
        elif name == "REDUCE":
            args, func = pop(), pop()
            stack.append(_reduce(func, args, pos))
        elif name == "BUILD":
            state = _take(pop())
            target = pop()
            _build(target, state, pos)
            stack.append(target)
        elif name == "STOP":
            result = _take(pop())
            if stack or marks:
                raise _Refused("not a readable pickle of a numpy array (values left on the stack at STOP)")
            return result
        else:  # INST, OBJ, NEWOBJ(_EX), PERSID, BINPERSID, EXT1/2/4, sets, out-of-band buffers
            raise _Refused(f"refused to unpickle opcode {name} at byte {pos} (only numpy arrays are allowed)")
    raise EOFError("pickle exhausted before seeing STOP")


def _global(module: str, attr: str) -> _Global:
    kind = _GLOBALS.get((module, attr))
    shown = f"{module}.{attr}"
    if kind is None:
        shown = shown if shown.isprintable() and len(shown) <= 100 else _clip(repr(shown))
        raise _Refused(f"refused to unpickle GLOBAL {shown} (only numpy arrays are allowed)")
    return _Global(kind, shown)


def _take(value: Any) -> Any:
    """A value leaving the stack for a container, a call or the result: a dtype or array must be complete."""
    if isinstance(value, _Pending):
        if value.value is None:
            raise _Refused(f"not a readable pickle of a numpy array (a numpy {value.kind} used before its state)")
        return value.value
    return value


def _dict_from(items: list[Any]) -> dict[Any, Any]:
    if len(items) % 2:
        raise _Refused("not a readable pickle of a numpy array (a dict with an odd number of items)")
    out = {}
    for key, value in zip(items[::2], items[1::2], strict=True):
        key = _take(key)
        if not isinstance(key, _KEYS):
            raise _Refused(f"not a readable pickle of a numpy array (a dict key of type {type(key).__name__})")
        out[key] = _take(value)
    return out


def _reduce(func: Any, args: Any, pos: int) -> Any:
    if not isinstance(func, _Global):
        raise _Refused(f"refused to unpickle a call of a {type(func).__name__} at byte {pos} "
                       "(only numpy arrays are allowed)")
    if not isinstance(args, tuple):
        raise _Refused(f"not a readable pickle of a numpy array ({func.shown} called on a {type(args).__name__})")
    if func.kind == _RECONSTRUCT:
        if not (len(args) == 3 and args[0] == _Global(_NDARRAY, "numpy.ndarray") and args[1] == (0,)
                and type(args[1][0]) is int and args[2] == b"b"):
            raise _Refused(f"not a readable pickle of a numpy array ({func.shown} called on {_show(args)}, not "
                           "on (numpy.ndarray, (0,), b'b'))")
        return _Pending("array")
    if func.kind == _DTYPE:
        if not (len(args) == 3 and type(args[0]) is str and args[1] in (False, 0) and args[2] in (True, 1)
                and type(args[1]) in (bool, int) and type(args[2]) in (bool, int)):
            raise _Refused(f"not a readable pickle of a numpy array (numpy.dtype called on {_show(args)})")
        if args[0] not in NUMERIC_TYPESTRS:
            raise _Refused(f"refused to unpickle dtype {_show(args[0])} (only bool, int, uint and float "
                           "arrays are allowed)")
        return _Pending("dtype", typestr=args[0])
    if func.kind == _SCALAR:
        if not (len(args) == 2 and isinstance(args[0], np.dtype) and type(args[1]) is bytes):
            raise _Refused(f"not a readable pickle of a numpy array ({func.shown} called on {_show(args)})")
        dtype, raw = args
        if len(raw) != dtype.itemsize:
            raise _Refused(f"not a readable pickle of a numpy array ({len(raw)} bytes for a scalar of {dtype})")
        return np.frombuffer(raw, dtype=dtype)[0]
    if func.kind == _FROMBUFFER:
        if not (len(args) == 4 and type(args[0]) is bytes and isinstance(args[1], np.dtype)
                and args[3] in ("C", "F")):
            raise _Refused(f"not a readable pickle of a numpy array ({func.shown} called on {_show(args)})")
        return _array(args[2], args[1], args[0], fortran=args[3] == "F")
    if func.kind == _ENCODE:
        if not (len(args) == 2 and type(args[0]) is str and args[1] in ("latin1", "latin-1")):
            raise _Refused(f"not a readable pickle of a numpy array (_codecs.encode called on {_show(args)})")
        try:
            return args[0].encode("latin1")
        except UnicodeEncodeError:
            raise _Refused("not a readable pickle of a numpy array (latin1 text with other characters)") from None
    if func.kind == _BYTES and args == ():
        return b""
    raise _Refused(f"not a readable pickle of a numpy array ({func.shown} called on {_show(args)})")


def _build(target: Any, state: Any, pos: int) -> None:
    if not isinstance(target, _Pending) or target.value is not None:
        raise _Refused(f"refused to unpickle BUILD at byte {pos} on {_kind(target)} "
                       "(only numpy arrays are allowed)")
    if target.kind == "dtype":
        if not (isinstance(state, tuple) and len(state) == 8 and state[0] == 3 and type(state[0]) is int
                and state[1] in _BYTE_ORDERS and state[2:] == (None, None, None, -1, -1, 0)
                and all(type(v) is int for v in state[5:])):
            raise _Refused(f"not a readable pickle of a numpy array (the state {_show(state)} is not that of a plain "
                           f"{target.typestr} dtype)")
        dtype = np.dtype(target.typestr)
        order = state[1]
        if (order == "|") != (dtype.itemsize == 1) and order != "=":
            raise _Refused(f"not a readable pickle of a numpy array (byte order {order!r} for {target.typestr})")
        target.value = dtype if order in ("|", "=") else dtype.newbyteorder(order)
        return
    if not (isinstance(state, tuple) and len(state) == 5 and state[0] == 1 and type(state[0]) is int
            and isinstance(state[2], np.dtype) and state[3] in (False, True) and type(state[3]) in (bool, int)
            and type(state[4]) is bytes):
        raise _Refused(f"not a readable pickle of a numpy array (array state {_show(state)}, expected "
                       "(1, shape, dtype, is_fortran, bytes))")
    target.value = _array(state[1], state[2], state[4], fortran=bool(state[3]))


def _array(shape: Any, dtype: np.dtype, raw: bytes, fortran: bool) -> np.ndarray:
    """The array of `shape` whose elements are `raw`, a copy; the byte count must be exactly shape x itemsize."""
    if not (isinstance(shape, tuple) and len(shape) <= MAX_DEPTH
            and all(type(d) is int and 0 <= d < 2**62 for d in shape)):
        raise _Refused(f"not a readable pickle of a numpy array (shape {_show(shape)})")
    count = math.prod(shape)
    if count * dtype.itemsize != len(raw):
        raise _Refused(f"not a readable pickle of a numpy array ({len(raw)} bytes for shape {shape} of {dtype}, "
                       f"which needs {count * dtype.itemsize})")
    order = "F" if fortran else "C"
    try:
        flat = np.frombuffer(raw, dtype=dtype, count=count)
        return flat.reshape(shape, order=order).copy(order=order)
    except ValueError as exc:  # a shape numpy cannot hold, even with no elements
        raise _Refused(f"not a readable pickle of a numpy array (shape {shape}: {_clip(str(exc))})") from None


def _check_result(result: Any) -> Any:
    """Refuse a result that holds a bare global, a cycle or nesting deeper than MAX_DEPTH."""
    done: set[int] = set()
    todo: list[tuple[Any, int, bool]] = [(result, 0, False)]
    path: set[int] = set()
    while todo:
        value, depth, leaving = todo.pop()
        if leaving:
            path.discard(id(value))
            done.add(id(value))
            continue
        if isinstance(value, _LEAVES):
            continue
        if not isinstance(value, list | tuple | dict):
            raise _Refused(f"refused to unpickle a result holding {_kind(value)} (only numpy arrays are allowed)")
        if id(value) in path:
            raise _Refused("not a readable pickle of a numpy array (a container that holds itself)")
        if id(value) in done:
            continue
        if depth >= MAX_DEPTH:
            raise _Refused(f"not a readable pickle of a numpy array (containers nested deeper than {MAX_DEPTH})")
        path.add(id(value))
        todo.append((value, depth, True))
        children = [*value.keys(), *value.values()] if isinstance(value, dict) else value
        todo.extend((child, depth + 1, False) for child in children)
    return result


def _leaf_count(obj: Any) -> int:
    """Elements of the array np.asarray would make of a nested list, a shared sublist counted each time it appears
    (the recursion is bounded: _check_result ran)."""
    counts: dict[int, int] = {}

    def count(value: Any) -> int:
        if isinstance(value, np.ndarray):
            return max(int(value.size), 1)
        if not isinstance(value, list | tuple):
            return 1
        if id(value) not in counts:
            counts[id(value)] = sum(count(v) for v in value)
        return counts[id(value)]

    return count(obj)


def _kind(value: Any) -> str:
    if isinstance(value, _Global):
        return f"the name {value.shown}"
    if isinstance(value, _Pending):
        return f"a numpy {value.kind}"
    return f"a {type(value).__name__}"


def _show(value: Any, depth: int = 0) -> str:
    """A short one-line picture of a value for an error message (never the repr of a whole container)."""
    if isinstance(value, tuple) and depth < 2:
        inner = ", ".join(_show(v, depth + 1) for v in value[:6])
        return f"({inner}{', ...' if len(value) > 6 else ',' if len(value) == 1 else ''})"
    if isinstance(value, _Global | _Pending):
        return _kind(value)
    if isinstance(value, np.ndarray):
        return f"<array {value.shape} {value.dtype}>"
    if isinstance(value, list | dict | tuple):
        return f"<{type(value).__name__} of {len(value)}>"
    if isinstance(value, bytes | str) and len(value) > 16:
        return f"<{len(value)} {'bytes' if isinstance(value, bytes) else 'characters'}>"
    return _clip(repr(value), 40)


def _clip(text: str, limit: int = 120) -> str:
    text = text.replace("\n", " ")
    return text if len(text) <= limit else text[: limit - 3] + "..."
