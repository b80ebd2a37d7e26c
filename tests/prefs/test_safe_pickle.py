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
