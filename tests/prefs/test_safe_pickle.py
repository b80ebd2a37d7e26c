from __future__ import annotations

import io
import os
import pickle

import numpy as np
import pytest

from prefmoe.errors import PrefMoEError
from prefmoe.prefs.safe_pickle import SafeUnpickler, load_array

ARRAYS = [
    np.arange(7, dtype=np.int64), np.array([0, 1, -1], np.int32), np.linspace(0, 1, 5),
    np.ones((4, 2), np.float32), np.array([[1.0, 0.0], [0.5, 0.5]]), np.arange(6).reshape(2, 3).T,
    np.array([True, False]),
]


@pytest.mark.parametrize("protocol", range(0, pickle.HIGHEST_PROTOCOL + 1))
def test_numpy_arrays_load_under_every_protocol(protocol, tmp_path):
    for i, arr in enumerate(ARRAYS):
        path = tmp_path / f"a{i}.pkl"
        path.write_bytes(pickle.dumps(arr, protocol=protocol))
        back = load_array(path)
        np.testing.assert_array_equal(back, arr)
        assert back.dtype == arr.dtype


def test_numpy_scalar_loads():
    assert SafeUnpickler(io.BytesIO(pickle.dumps(np.int64(3))), "s").load() == 3


class _Exploit:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_malicious_pickle_is_refused_and_runs_nothing(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "human_label_x.pkl"
    path.write_bytes(pickle.dumps(_Exploit(str(marker))))
    with pytest.raises(PrefMoEError, match=r"human_label_x.pkl: refused to unpickle GLOBAL (posix|os|nt)\.system "
                                           r"\(only numpy arrays are allowed\)"):
        load_array(path)
    assert not marker.exists()


class _ArrayWithPayload:
    def __reduce__(self):
        return (eval, ("1 + 1",))


def test_builtins_eval_is_refused(tmp_path):
    path = tmp_path / "x.pkl"
    path.write_bytes(pickle.dumps([np.zeros(2), _ArrayWithPayload()]))
    with pytest.raises(PrefMoEError, match="refused to unpickle GLOBAL builtins.eval"):
        load_array(path)


def test_codecs_encode_admits_only_latin1(tmp_path):
    # A protocol-2 style call of _codecs.encode with another codec must not be accepted.
    payload = b"\x80\x02c_codecs\nencode\nX\x03\x00\x00\x00abcX\x06\x00\x00\x00rot_13\x86R."
    path = tmp_path / "x.pkl"
    path.write_bytes(payload)
    with pytest.raises(PrefMoEError, match="not a readable pickle"):
        load_array(path)


def test_object_dtype_array_is_refused(tmp_path):
    path = tmp_path / "x.pkl"
    path.write_bytes(pickle.dumps(np.array([1, "a"], dtype=object)))
    with pytest.raises(PrefMoEError, match="x.pkl"):
        load_array(path)


def test_non_array_pickle_is_refused(tmp_path):
    path = tmp_path / "x.pkl"
    path.write_bytes(pickle.dumps({"a": 1}))
    with pytest.raises(PrefMoEError, match="holds a dict, expected a numpy array"):
        load_array(path)


def test_truncated_pickle_is_a_clear_error(tmp_path):
    path = tmp_path / "x.pkl"
    path.write_bytes(pickle.dumps(np.arange(100))[:40])
    with pytest.raises(PrefMoEError, match="x.pkl: not a readable pickle"):
        load_array(path)


NUMERIC = ["?", "i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8", "f2", "f4", "f8", ">i4", ">f8", ">u2"]


def _layouts(dtype: str) -> dict[str, np.ndarray]:
    base = (np.arange(24) % 7).astype(dtype)
    return {"1d": base, "3d": base.reshape(2, 3, 4), "fortran": np.asfortranarray(base.reshape(4, 6)),
            "strided": base.reshape(4, 6)[:, ::2], "0d": np.array(base[3]), "empty": base[:0].reshape(0, 3)}


@pytest.mark.parametrize("protocol", range(0, pickle.HIGHEST_PROTOCOL + 1))
@pytest.mark.parametrize("dtype", NUMERIC)
def test_every_numeric_dtype_and_layout_loads_equal_to_what_was_pickled(protocol, dtype, tmp_path):
    for name, arr in _layouts(dtype).items():
        path = tmp_path / f"{name}.pkl"
        path.write_bytes(pickle.dumps(arr, protocol=protocol))
        back = load_array(path)
        assert back.dtype == arr.dtype and back.shape == arr.shape, name
        np.testing.assert_array_equal(back, arr)
        fortran_only = arr.flags.f_contiguous and not arr.flags.c_contiguous
        assert back.flags.f_contiguous if fortran_only else back.flags.c_contiguous, name
        assert back.flags.writeable and back.flags.owndata, name


@pytest.mark.parametrize("protocol", [0, 2, 4])
def test_numpy_1x_module_names_load_too(protocol, tmp_path):
    # numpy 1.x (which wrote the released Uni-RLHF files) names numpy.core.multiarray; protocol 4 writes the name
    # as a length-prefixed string, whose length byte changes with it.
    arr = np.asfortranarray(np.arange(6, dtype=np.float32).reshape(2, 3))  # F order: not protocol 5's buffer path
    raw = pickle.dumps(arr, protocol=protocol)
    assert b"numpy._core.multiarray" in raw
    old = raw.replace(b"\x8c\x16numpy._core.multiarray", b"\x8c\x15numpy.core.multiarray")
    old = old.replace(b"numpy._core.multiarray", b"numpy.core.multiarray")
    path = tmp_path / "old.pkl"
    path.write_bytes(old)
    back = load_array(path)
    np.testing.assert_array_equal(back, arr)
    assert back.flags.f_contiguous


def test_protocol_5_numpy_1x_frombuffer_name_loads(tmp_path):
    arr = np.arange(5, dtype=np.int16)
    raw = pickle.dumps(arr, protocol=5)
    old = raw.replace(b"\x8c\x13numpy._core.numeric", b"\x8c\x12numpy.core.numeric")
    assert old != raw
    path = tmp_path / "old5.pkl"
    path.write_bytes(old)
    np.testing.assert_array_equal(load_array(path), arr)


@pytest.mark.parametrize("protocol", range(0, pickle.HIGHEST_PROTOCOL + 1))
def test_numpy_scalars_of_every_numeric_dtype_load_with_their_dtype(protocol):
    for dtype in NUMERIC:
        value = np.array([5], dtype=dtype)[0]
        back = SafeUnpickler(io.BytesIO(pickle.dumps(value, protocol=protocol)), "s").load()
        assert isinstance(back, np.generic) and back.dtype == value.dtype and back == value


@pytest.mark.parametrize("protocol", range(0, pickle.HIGHEST_PROTOCOL + 1))
def test_plain_containers_of_arrays_numbers_and_strings_load_as_written(protocol):
    value = {"labels": np.array([0, 1, -1]), "n": 3, "name": "hopper-medium-replay-v2", "ratio": 0.5,
             "pairs": [(1, 2), (3, 4)], "none": None, "flag": True, 7: b"raw", "nested": {"a": [np.zeros(2)]}}
    back = SafeUnpickler(io.BytesIO(pickle.dumps(value, protocol=protocol)), "s").load()
    assert set(back) == set(value)
    np.testing.assert_array_equal(back["labels"], value["labels"])
    assert {k: v for k, v in back.items() if k not in ("labels", "nested")} == {
        k: v for k, v in value.items() if k not in ("labels", "nested")}
    np.testing.assert_array_equal(back["nested"]["a"][0], np.zeros(2))


def test_a_shared_array_keeps_its_identity_within_one_file():
    arr = np.arange(3)
    back = SafeUnpickler(io.BytesIO(pickle.dumps([arr, arr], protocol=2)), "s").load()
    assert back[0] is back[1]


@pytest.mark.parametrize("protocol", [0, 2, 4])
def test_a_pickled_list_of_numbers_loads_as_an_array(protocol, tmp_path):
    path = tmp_path / "x.pkl"
    path.write_bytes(pickle.dumps([[1, 0], [0.5, 0.5]], protocol=protocol))
    np.testing.assert_array_equal(load_array(path), np.array([[1, 0], [0.5, 0.5]]))


def test_a_list_of_text_is_refused_as_not_numbers(tmp_path):
    path = tmp_path / "x.pkl"
    path.write_bytes(pickle.dumps(["a", "b"]))
    with pytest.raises(PrefMoEError, match=r"x.pkl: holds an array of <U1 values, expected numbers"):
        load_array(path)


def test_a_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(PrefMoEError, match="nope.pkl: no such file"):
        load_array(tmp_path / "nope.pkl")


def test_loading_never_calls_pickle_machinery(tmp_path, monkeypatch):
    # The reader interprets opcodes itself: a pickle.Unpickler (or numpy's reconstruct) is never involved.
    def fail(*_a, **_k):
        raise AssertionError("pickle machinery was called")

    path = tmp_path / "x.pkl"
    path.write_bytes(pickle.dumps(np.arange(4), protocol=2))
    monkeypatch.setattr(pickle, "Unpickler", fail)
    monkeypatch.setattr(pickle, "loads", fail)
    monkeypatch.setattr(pickle, "load", fail)
    monkeypatch.setattr(np._core.multiarray, "_reconstruct", fail)
    np.testing.assert_array_equal(load_array(path), np.arange(4))
