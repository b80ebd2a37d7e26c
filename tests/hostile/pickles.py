"""Hostile and broken pickles, written opcode by opcode (none of them is ever given to `pickle` to load).

`hostile_corpus(marker)` maps a case name to the bytes of one file; every case must be refused by the label reader
with one line naming the file. Payloads that would run code `touch` the `marker` path when they succeed.
"""

from __future__ import annotations

import os
import pickle
import struct
import subprocess
import warnings

import numpy as np

PROTO2, STOP, REDUCE, BUILD, MARK, TUPLE = b"\x80\x02", b".", b"R", b"b", b"(", b"t"
NONE, TRUE, FALSE = b"N", b"\x88", b"\x89"


def G(module: str, name: str) -> bytes:
    return b"c" + f"{module}\n{name}\n".encode()


def S(text: str) -> bytes:
    raw = text.encode()
    return b"X" + struct.pack("<I", len(raw)) + raw


def B(raw: bytes) -> bytes:
    return b"B" + struct.pack("<I", len(raw)) + raw


def I(n: int) -> bytes:  # noqa: E743  (the opcode's name)
    if -(2**31) <= n < 2**31:
        return b"J" + struct.pack("<i", n)
    raw = n.to_bytes((n.bit_length() + 8) // 8, "little", signed=True)
    return b"\x8a" + bytes([len(raw)]) + raw


def T(*items: bytes) -> bytes:
    return MARK + b"".join(items) + TUPLE


def dtype(typestr: str, order: str = "<", flags: int = 0, state: bytes | None = None) -> bytes:
    """numpy.dtype(typestr) with a BUILD state (numpy's own unless `state` or `flags` say otherwise)."""
    state = state or T(I(3), S(order), NONE, NONE, NONE, I(-1), I(-1), I(flags))
    return G("numpy", "dtype") + T(S(typestr), FALSE, TRUE) + REDUCE + state + BUILD


def reconstruct(state: bytes, module: str = "numpy._core.multiarray") -> bytes:
    """numpy's protocol-2 array layout around an arbitrary BUILD state."""
    return G(module, "_reconstruct") + T(G("numpy", "ndarray"), T(I(0)), B(b"b")) + REDUCE + state + BUILD


def array_state(shape: tuple[int, ...], dtype_bytes: bytes, raw: bytes, fortran: bool = False) -> bytes:
    return T(I(1), T(*(I(d) for d in shape)), dtype_bytes, TRUE if fortran else FALSE, B(raw))


def program(body: bytes) -> bytes:
    return PROTO2 + body + STOP


class Reduce:
    """An object whose pickle calls `func(*args)`: how code-execution payloads are made."""

    def __init__(self, func: object, args: tuple) -> None:
        self.func, self.args = func, args

    def __reduce__(self) -> tuple:
        return self.func, self.args


class Plain:
    """A plain object: protocols 0-1 pickle it through copyreg._reconstructor."""


def _numpy_dumps(value: object, protocol: int) -> bytes:
    return pickle.dumps(value, protocol=protocol)


def hostile_corpus(marker: str) -> dict[str, bytes]:
    touch = f"touch {marker}"
    cases: dict[str, bytes] = {}
    i8 = dtype("i8")

    # --- the memory-corruption payloads: numpy's callables on states numpy never writes
    cleared_object = dtype("O8", order="|", flags=0)
    cases["dtype_flags_cleared_then_ndarray_call"] = program(
        G("numpy", "ndarray") + T(T(I(4)), cleared_object, B(b"A" * 32)) + REDUCE)
    cases["dtype_flags_cleared_in_reconstruct"] = program(reconstruct(array_state((4,), cleared_object, b"A" * 32)))
    cases["numeric_dtype_with_object_flags"] = program(reconstruct(array_state((4,), dtype("i8", flags=63),
                                                                                b"A" * 32)))
    cases["scalar_with_flag_cleared_dtype"] = program(
        G("numpy.core.multiarray", "scalar") + T(cleared_object, B(b"A" * 8)) + REDUCE)
    cases["scalar_with_flag_cleared_dtype_numpy2_name"] = program(
        G("numpy._core.multiarray", "scalar") + T(cleared_object, B(b"A" * 8)) + REDUCE)
    cases["scalar_with_wrong_byte_count"] = program(G("numpy._core.multiarray", "scalar") + T(i8, B(b"A" * 3))
                                                    + REDUCE)
    cases["ndarray_offset_minus_4096"] = program(
        G("numpy", "ndarray") + T(T(I(4)), i8, B(b"A" * 32), I(-4096)) + REDUCE)
    cases["ndarray_without_buffer"] = program(G("numpy", "ndarray") + T(T(I(100_000)), i8) + REDUCE)
    cases["ndarray_strides_out_of_bounds"] = program(
        G("numpy", "ndarray") + T(T(I(4)), i8, B(b"A" * 32), I(0), T(I(1 << 40))) + REDUCE)
    cases["dtype_direct_call_with_object_typestr"] = program(G("numpy", "dtype") + T(S("O"), FALSE, TRUE) + REDUCE)
    cases["dtype_state_with_fields_on_numeric"] = program(reconstruct(array_state(
        (1,), dtype("i8", state=T(I(3), S("|"), NONE, T(S("a")), b"}", I(8), I(1), I(16))), b"A" * 8)))
    cases["dtype_state_version_4_metadata"] = program(reconstruct(array_state(
        (1,), dtype("i8", state=T(I(4), S("<"), NONE, NONE, NONE, I(-1), I(-1), I(0), b"}")), b"A" * 8)))
    cases["dtype_elsize_changed"] = program(reconstruct(array_state(
        (1,), dtype("i8", state=T(I(3), S("<"), NONE, NONE, NONE, I(4096), I(-1), I(0))), b"A" * 8)))
    cases["dtype_byte_order_garbage"] = program(reconstruct(array_state((1,), dtype("i8", order="X"), b"A" * 8)))
    cases["dtype_build_twice"] = program(reconstruct(array_state((1,), dtype("i8") + T(I(3), S("|"), NONE, NONE,
                                                                                         NONE, I(-1), I(-1), I(63))
                                                                 + BUILD, b"A" * 8)))
    cases["dtype_used_before_build"] = program(reconstruct(array_state(
        (1,), G("numpy", "dtype") + T(S("i8"), FALSE, TRUE) + REDUCE, b"A" * 8)))

    # --- arrays numpy can pickle but a label file must not hold
    structured = np.zeros(3, dtype=[("a", "<i4"), ("b", "<f8")])
    for p in (2, 5):
        cases[f"structured_dtype_p{p}"] = _numpy_dumps(structured, p)
        cases[f"object_array_p{p}"] = _numpy_dumps(np.array([1, "a", None], dtype=object), p)
    for name, arr in {
        "complex_array": np.ones(3, np.complex128), "unicode_array": np.array(["ab", "c"]),
        "bytes_array": np.array([b"ab", b"c"]), "datetime_array": np.array(["2024-01-01"], dtype="datetime64[D]"),
        "timedelta_array": np.array([1], dtype="timedelta64[s]"), "longdouble_array": np.ones(2, np.longdouble),
        "void_array": np.zeros(2, dtype="V4"),
        "object_scalar_in_list": [np.int64(1), np.array([None], dtype=object)],
    }.items():
        cases[name] = _numpy_dumps(arr, 2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PendingDeprecationWarning)  # np.matrix is deprecated, and a subclass
        cases["matrix_subclass"] = _numpy_dumps(np.matrix([[1, 2]]), 2)
    cases["masked_array"] = _numpy_dumps(np.ma.array([1, 2], mask=[0, 1]), 2)
    cases["record_array"] = _numpy_dumps(np.rec.array([(1, 2.0)], dtype=[("a", "i4"), ("b", "f8")]), 2)

    # --- byte counts and shapes that do not add up
    cases["byte_count_short"] = program(reconstruct(array_state((10,), i8, b"A" * 8)))
    cases["byte_count_long"] = program(reconstruct(array_state((1,), i8, b"A" * 16)))
    cases["zero_d_without_bytes"] = program(reconstruct(array_state((), i8, b"")))
    cases["huge_shape_few_bytes"] = program(reconstruct(array_state((2**40, 2**40), i8, b"A" * 8)))
    cases["huge_empty_shape"] = program(reconstruct(array_state((0, 2**70), i8, b"")))
    cases["negative_shape"] = program(reconstruct(array_state((-1,), i8, b"")))
    cases["negative_dims_whose_product_fits"] = program(reconstruct(array_state((-2, -4), i8, b"A" * 64)))
    cases["bool_in_shape"] = program(reconstruct(T(I(1), T(TRUE), dtype("b1", "|"), FALSE, B(b"\x01"))))
    cases["shape_is_a_list"] = program(reconstruct(T(I(1), b"]" + I(1) + b"a", i8, FALSE, B(b"A" * 8))))
    cases["sixty_five_dimensions"] = program(reconstruct(array_state((1,) * 65, i8, b"A" * 8)))
    cases["array_state_version_2"] = program(reconstruct(T(I(2), T(I(1)), i8, FALSE, B(b"A" * 8))))
    cases["array_state_data_is_a_list"] = program(reconstruct(T(I(1), T(I(1)), i8, FALSE, b"]" + I(5) + b"a")))
    cases["array_build_twice"] = program(reconstruct(array_state((1,), i8, b"A" * 8)) + array_state(
        (4,), i8, b"A" * 8) + BUILD)
    cases["frombuffer_wrong_size"] = program(G("numpy._core.numeric", "_frombuffer") + T(B(b"A" * 12), i8, T(I(2)),
                                                                                         S("C")) + REDUCE)
    cases["frombuffer_order_K"] = program(G("numpy.core.numeric", "_frombuffer") + T(B(b"A" * 8), i8, T(I(1)),
                                                                                     S("K")) + REDUCE)
    cases["frombuffer_negative_shape"] = program(G("numpy._core.numeric", "_frombuffer") + T(B(b"A" * 16), i8,
                                                                                             T(I(-2)), S("C")) + REDUCE)
    cases["reconstruct_with_other_shape"] = program(
        G("numpy._core.multiarray", "_reconstruct") + T(G("numpy", "ndarray"), T(I(5)), B(b"b")) + REDUCE)
    cases["reconstruct_of_dtype"] = program(
        G("numpy._core.multiarray", "_reconstruct") + T(G("numpy", "dtype"), T(I(0)), B(b"b")) + REDUCE)
    cases["build_on_a_list"] = program(b"]" + b"}" + BUILD)
    cases["build_on_a_global"] = program(G("numpy", "ndarray") + b"}" + S("x") + I(1) + b"s" + BUILD)
    cases["call_of_a_list"] = program(b"]" + T() + REDUCE)
    cases["bare_global_in_result"] = program(G("numpy", "ndarray"))

    # --- code execution
    for p in range(pickle.HIGHEST_PROTOCOL + 1):
        cases[f"os_system_p{p}"] = pickle.dumps(Reduce(os.system, (touch,)), protocol=p)
    cases["builtins_eval"] = pickle.dumps(Reduce(eval, (f"__import__('os').system({touch!r})",)), protocol=2)
    cases["builtins_exec"] = pickle.dumps(Reduce(exec, (f"import os; os.system({touch!r})",)), protocol=4)
    cases["builtins_import"] = program(G("builtins", "__import__") + T(S("os")) + REDUCE)
    cases["builtins_getattr"] = program(G("builtins", "getattr") + T(G("numpy", "ndarray"), S("__init__")) + REDUCE)
    cases["subprocess_popen"] = pickle.dumps(Reduce(subprocess.Popen, (["touch", marker],)), protocol=3)
    cases["subprocess_check_output"] = pickle.dumps(Reduce(subprocess.check_output, (["touch", marker],)),
                                                    protocol=5)
    inner = pickle.dumps(Reduce(os.system, (touch,)), protocol=2)
    cases["nested_pickle_loads"] = pickle.dumps(Reduce(pickle.loads, (inner,)), protocol=2)
    cases["nested_pickle_as_bytes_in_list"] = pickle.dumps([np.zeros(2), inner], protocol=2)
    cases["numpy_load_allow_pickle"] = program(G("numpy", "load") + T(S(marker), NONE, TRUE) + REDUCE)
    cases["numpy_frombuffer_public"] = program(G("numpy", "frombuffer") + T(B(b"A" * 8)) + REDUCE)
    cases["reconstruct_of_os_system"] = program(
        G("numpy._core.multiarray", "_reconstruct") + T(G("posix", "system"), T(S(touch)), B(b"b")) + REDUCE)
    cases["payload_in_list_of_arrays"] = pickle.dumps([np.zeros(2), Reduce(os.system, (touch,))], protocol=2)
    cases["payload_in_dict_of_arrays"] = pickle.dumps({"labels": np.zeros(2), "x": Reduce(os.system, (touch,))},
                                                      protocol=4)
    cases["os_system_by_module_name"] = pickle.dumps(Reduce(os.system, (touch,)), protocol=0).replace(b"posix", b"os")
    cases["copyreg_reconstructor"] = pickle.dumps(Plain(), protocol=0)
    cases["inst_opcode"] = b"(S'" + touch.encode() + b"'\nios\nsystem\n."
    cases["inst_opcode_with_allowed_class"] = b"(I4\ninumpy\nndarray\n."
    cases["obj_opcode"] = b"(cos\nsystem\nS'" + touch.encode() + b"'\no."
    cases["obj_opcode_with_allowed_class"] = b"(cnumpy\nndarray\nK\x04o."
    cases["newobj_opcode"] = program(G("numpy", "ndarray") + T(T(I(4))) + b"\x81")
    cases["newobj_ex_opcode"] = program(G("numpy", "ndarray") + T(T(I(4))) + b"}" + b"\x92")
    cases["persid_opcode"] = b"P" + touch.encode() + b"\n."
    cases["binpersid_opcode"] = PROTO2 + S(touch) + b"Q."
    cases["ext1_opcode"] = PROTO2 + b"\x82\x01."
    cases["ext2_opcode"] = PROTO2 + b"\x83\x01\x00."
    cases["ext4_opcode"] = PROTO2 + b"\x84\x01\x00\x00\x00."
    cases["codecs_rot13"] = program(G("_codecs", "encode") + T(S("abc"), S("rot_13")) + REDUCE)
    cases["codecs_zlib"] = program(G("_codecs", "encode") + T(B(b"abc"), S("zlib_codec")) + REDUCE)
    cases["codecs_non_latin1_text"] = program(G("_codecs", "encode") + T(S("\u20ac"), S("latin1")) + REDUCE)
    cases["bytes_allocation_bomb"] = program(G("builtins", "bytes") + T(I(10**12)) + REDUCE)
    cases["bytearray_call"] = program(G("builtins", "bytearray") + T(I(10**12)) + REDUCE)
    cases["stack_global_of_non_strings"] = b"\x80\x04" + I(1) + I(2) + b"\x93."
    cases["stack_global_with_newline"] = b"\x80\x04" + S("os\nsystem") + S("x") + b"\x93."

    # --- broken streams
    good = {p: pickle.dumps(np.arange(12, dtype=np.int64).reshape(3, 4), protocol=p) for p in (0, 2, 4, 5)}
    for p, raw in good.items():
        for cut in (1, len(raw) // 3, len(raw) // 2, len(raw) - 1):
            cases[f"truncated_p{p}_at_{cut}"] = raw[:cut]
    rng = np.random.default_rng(0)
    for k in range(6):
        cases[f"garbage_{k}"] = rng.integers(0, 256, size=int(rng.integers(1, 400)), dtype=np.uint8).tobytes()
    cases["garbage_after_proto"] = PROTO2 + rng.integers(0, 256, size=200, dtype=np.uint8).tobytes()
    cases["empty_file"] = b""
    cases["only_proto"] = PROTO2
    cases["protocol_6"] = b"\x80\x06N."
    cases["text_file"] = b"idx1,idx2,label\n0,5,1\n"
    cases["npy_file_instead"] = b"\x93NUMPY\x01\x00v\x00{'descr': '<i8', 'fortran_order': False, 'shape': (1,), }"
    cases["values_left_at_stop"] = PROTO2 + NONE + NONE + STOP
    cases["mark_left_at_stop"] = PROTO2 + MARK + NONE + STOP
    cases["pop_on_empty_stack"] = PROTO2 + b"0" + STOP
    cases["append_to_non_list"] = PROTO2 + NONE + I(1) + b"a" + STOP
    cases["memo_get_never_put"] = PROTO2 + b"h\x05" + STOP
    cases["list_that_holds_itself"] = PROTO2 + b"]q\x00h\x00a" + STOP
    cases["lists_nested_100_deep"] = PROTO2 + b"]" * 100 + b"a" * 99 + STOP
    cases["lists_nested_100000_deep"] = PROTO2 + b"]" * 100_000 + b"a" * 99_999 + STOP
    leaf = MARK + b"K\x00" * 1000 + b"l" + b"q\x00" + b"0"  # a list of 1000 numbers, memoized and popped
    row = MARK + b"h\x00" * 1000 + b"l" + b"q\x01" + b"0"  # 1000 references to it
    cases["shared_sublists_bomb"] = PROTO2 + leaf + row + MARK + b"h\x01" * 1000 + b"l" + STOP
    cases["huge_text_long"] = b"L" + b"9" * 100_000 + b"L\n."
    cases["huge_binbytes8_length"] = b"\x80\x04\x8e" + (2**62).to_bytes(8, "little") + b"abc."
    cases["array_as_dict_key"] = program(b"}" + reconstruct(array_state((1,), i8, b"A" * 8)) + I(1) + b"s")
    cases["odd_dict_items"] = program(MARK + I(1) + b"d")
    cases["empty_set"] = b"\x80\x04\x8f."
    cases["frozenset"] = b"\x80\x04(K\x01\x91."
    cases["next_buffer_out_of_band"] = b"\x80\x05\x97."
    cases["readonly_buffer"] = b"\x80\x05" + B(b"x") + b"\x98."
    return cases
