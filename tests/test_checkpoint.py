from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from prefmoe import digest
from prefmoe.checkpoint import checkpoint_digest, flatten_state, load_checkpoint, save_checkpoint
from prefmoe.errors import PrefMoEError


def _state() -> dict:
    g = torch.Generator().manual_seed(0)
    return {"w": torch.randn(4, 3, generator=g), "b": torch.zeros(3), "np": np.arange(5, dtype=np.int64),
            "opt": {"step": 7, "lr": 0.001, "groups": [(1, 2), [3.5]]}, "name": "mr"}


def _equal(a: object, b: object) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return type(a) is type(b) and len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return a == b and type(a) is type(b)


def test_round_trip_keeps_every_tensor_array_and_value(tmp_path: Path) -> None:
    save_checkpoint(tmp_path / "c", _state(), {"epoch": 3})
    state, meta = load_checkpoint(tmp_path / "c")
    assert _equal(state, _state()) and meta == {"epoch": 3}


def test_a_nan_or_an_infinity_comes_back_as_itself_from_a_standard_json_file(tmp_path: Path) -> None:
    state = {"best_val_loss": float("inf"), "low": -float("inf"), "best_val_accuracy": float("nan"),
             "np": np.float32("nan"), "ok": 0.5}
    save_checkpoint(tmp_path / "c", state)

    def refuse(token: str) -> None:
        raise AssertionError(f"{token} is not JSON")

    json.loads((tmp_path / "c.json").read_text(), parse_constant=refuse)
    back, _ = load_checkpoint(tmp_path / "c")
    assert back["best_val_loss"] == float("inf") and back["low"] == -float("inf") and back["ok"] == 0.5
    assert np.isnan(back["best_val_accuracy"]) and np.isnan(back["np"]) and type(back["np"]) is float


def test_the_safetensors_file_records_the_checksum_of_its_content(tmp_path: Path) -> None:
    save_checkpoint(tmp_path / "c", _state())
    data = (tmp_path / "c.safetensors").read_bytes()
    assert digest.metadata(data)[digest.DIGEST_KEY] == digest.content_digest(data)


def test_the_same_state_writes_the_same_bytes(tmp_path: Path) -> None:
    save_checkpoint(tmp_path / "a", _state(), {"k": 1})
    save_checkpoint(tmp_path / "b", _state(), {"k": 1})
    for ext in (".safetensors", ".json"):
        assert (tmp_path / f"a{ext}").read_bytes() == (tmp_path / f"b{ext}").read_bytes()


@pytest.mark.parametrize("which", [".safetensors", ".json"])
def test_every_flipped_byte_is_an_error_or_loads_the_original_state(tmp_path: Path, which: str) -> None:
    save_checkpoint(tmp_path / "c", _state(), {"epoch": 3})
    path = tmp_path / f"c{which}"
    original = path.read_bytes()
    outcomes = {"error": 0, "same": 0}
    for i in range(len(original)):
        flipped = bytearray(original)
        flipped[i] ^= 0x10
        path.write_bytes(bytes(flipped))
        try:
            state, meta = load_checkpoint(tmp_path / "c")
        except PrefMoEError as exc:
            assert "\n" not in str(exc) and str(tmp_path / "c") in str(exc)
            outcomes["error"] += 1
            continue
        assert _equal(state, _state()) and meta == {"epoch": 3}, f"byte {i} changed the state silently"
        outcomes["same"] += 1
    assert outcomes["error"] > 0.9 * len(original)


@pytest.mark.parametrize("cut", [0, 7, 8, 100, -1])
def test_a_truncated_safetensors_file_is_a_corrupt_checkpoint(tmp_path: Path, cut: int) -> None:
    save_checkpoint(tmp_path / "c", _state())
    path = tmp_path / "c.safetensors"
    path.write_bytes(path.read_bytes()[:cut])
    with pytest.raises(PrefMoEError, match=r"/c: corrupt checkpoint"):
        load_checkpoint(tmp_path / "c")


def test_random_bytes_are_a_corrupt_checkpoint(tmp_path: Path) -> None:
    save_checkpoint(tmp_path / "c", _state())
    (tmp_path / "c.safetensors").write_bytes(os.urandom(5000))
    with pytest.raises(PrefMoEError, match=r"/c: corrupt checkpoint"):
        load_checkpoint(tmp_path / "c")


def test_a_json_file_from_another_save_is_refused(tmp_path: Path) -> None:
    save_checkpoint(tmp_path / "c", _state(), {"epoch": 3})
    save_checkpoint(tmp_path / "d", _state(), {"epoch": 4})
    (tmp_path / "c.json").write_bytes((tmp_path / "d.json").read_bytes())
    with pytest.raises(PrefMoEError, match=r"c.json: does not match c.safetensors"):
        load_checkpoint(tmp_path / "c")


def test_a_checkpoint_written_before_checksums_still_loads(tmp_path: Path) -> None:
    tensors, skeleton = flatten_state(_state())
    save_file(tensors, str(tmp_path / "old.safetensors"))
    (tmp_path / "old.json").write_text(json.dumps({"skeleton": skeleton, "meta": {"epoch": 1}}))
    state, meta = load_checkpoint(tmp_path / "old")
    assert _equal(state, _state()) and meta == {"epoch": 1}


def test_the_digest_tells_other_weights_apart_and_reads_a_file_without_a_recorded_one(tmp_path: Path) -> None:
    save_checkpoint(tmp_path / "a", _state())
    save_checkpoint(tmp_path / "same", _state())
    other = _state()
    other["w"][0, 0] += 1e-6  # one weight a rounding away, as a model trained again on another machine has
    save_checkpoint(tmp_path / "b", other)
    assert checkpoint_digest(tmp_path / "a") == checkpoint_digest(tmp_path / "same")
    assert checkpoint_digest(tmp_path / "a") != checkpoint_digest(tmp_path / "b")
    tensors, skeleton = flatten_state(_state())  # written before checksums: the digest is computed
    save_file(tensors, str(tmp_path / "old.safetensors"))
    assert checkpoint_digest(tmp_path / "old") == digest.content_digest((tmp_path / "old.safetensors").read_bytes())
    with pytest.raises(PrefMoEError, match="missing.safetensors"):
        checkpoint_digest(tmp_path / "missing")
    (tmp_path / "junk.safetensors").write_bytes(b"\x05")
    with pytest.raises(PrefMoEError, match="junk.safetensors: unreadable checkpoint"):
        checkpoint_digest(tmp_path / "junk")


def test_a_skeleton_that_points_nowhere_is_a_corrupt_checkpoint(tmp_path: Path) -> None:
    tensors, _ = flatten_state(_state())
    save_file(tensors, str(tmp_path / "old.safetensors"))
    (tmp_path / "old.json").write_text(json.dumps({"skeleton": {"__tensor__": "nope"}, "meta": {}}))
    with pytest.raises(PrefMoEError, match=r"old: corrupt checkpoint"):
        load_checkpoint(tmp_path / "old")


def test_checkpoint_files_get_the_mode_the_umask_gives(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        save_checkpoint(tmp_path / "c", _state())
    finally:
        os.umask(old)
    assert {p.stat().st_mode & 0o777 for p in tmp_path.iterdir()} == {0o644}
