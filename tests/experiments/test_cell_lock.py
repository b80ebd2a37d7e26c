"""A cell is run by one runner at a time: the lock is exclusive, released after use, taken over when its holder on
this host is gone, and respected when it comes from another host."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

from prefmoe.experiments.cell_lock import LOCK_NAME, cell_lock, is_held, read_holder


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_the_lock_is_held_inside_the_block_and_released_after(tmp_path: Path) -> None:
    with cell_lock(tmp_path) as holder:
        assert holder is None
        assert read_holder(tmp_path)["pid"] == os.getpid()
    assert read_holder(tmp_path) is None


def test_a_held_cell_is_refused_to_a_second_taker_and_names_the_holder(tmp_path: Path) -> None:
    with cell_lock(tmp_path) as first, cell_lock(tmp_path) as second:
        assert first is None
        assert second is not None and second["pid"] == os.getpid()
        assert (tmp_path / LOCK_NAME).exists()  # the refused taker does not release the holder's lock
    assert read_holder(tmp_path) is None


def test_a_lock_of_a_gone_process_on_this_host_is_taken_over(tmp_path: Path) -> None:
    (tmp_path / LOCK_NAME).write_text(json.dumps({"host": socket.gethostname(), "pid": _dead_pid()}))
    with cell_lock(tmp_path) as holder:
        assert holder is None and read_holder(tmp_path)["pid"] == os.getpid()


def test_is_held_is_true_for_a_live_holder_or_another_host_and_false_for_none_or_a_gone_one(tmp_path: Path) -> None:
    assert not is_held(tmp_path)
    with cell_lock(tmp_path):
        assert is_held(tmp_path)
    (tmp_path / LOCK_NAME).write_text(json.dumps({"host": socket.gethostname(), "pid": _dead_pid()}))
    assert not is_held(tmp_path)
    (tmp_path / LOCK_NAME).write_text(json.dumps({"host": "elsewhere.example", "pid": 1}))
    assert is_held(tmp_path)


def test_a_lock_from_another_host_or_unreadable_is_respected(tmp_path: Path) -> None:
    (tmp_path / LOCK_NAME).write_text(json.dumps({"host": "elsewhere.example", "pid": 1}))
    with cell_lock(tmp_path) as holder:
        assert holder == {"host": "elsewhere.example", "pid": 1}
    assert read_holder(tmp_path) == {"host": "elsewhere.example", "pid": 1}
    (tmp_path / LOCK_NAME).write_text("{half a reco")
    with cell_lock(tmp_path) as holder:
        assert holder == {}


def test_held_lock_waits_for_the_holder_and_then_holds_the_folder(tmp_path):
    import json
    import os
    import socket
    import threading
    import time

    from prefmoe.experiments.cell_lock import LOCK_NAME, held_lock, read_holder

    folder = tmp_path / "reward"
    folder.mkdir()
    (folder / LOCK_NAME).write_text(json.dumps({"host": socket.gethostname(), "pid": os.getpid()}))  # alive
    events: list[str] = []

    def waiter() -> None:
        with held_lock(folder, log=events.append, poll_s=0.02):
            events.append("held")
            assert read_holder(folder)["started"] > 0  # its own record, not the one it waited for

    thread = threading.Thread(target=waiter)
    thread.start()
    time.sleep(0.2)
    assert events and events[0].startswith("waiting for") and "held" not in events
    (folder / LOCK_NAME).unlink()  # the other runner finishes
    thread.join(timeout=5)
    assert events[-1] == "held" and read_holder(folder) is None
