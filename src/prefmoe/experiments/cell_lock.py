"""One runner per cell: a lock file in the cell's folder, so two sweeps over one folder never run a cell twice.

`cells/<cell_id>/.lock` is created exclusively (O_EXCL) and names the host and process holding the cell. A lock
left by a process of this host that is gone is stale and taken over; a lock from another host is respected, since
its process cannot be checked from here (delete the file when that runner is known to be gone).
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

LOCK_NAME = ".lock"


def _create(path: Path, record: dict[str, Any]) -> bool:
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)  # less the umask
    except FileExistsError:
        return False
    with os.fdopen(fd, "w") as f:
        json.dump(record, f)
    return True


def read_holder(cell_dir: Path) -> dict[str, Any] | None:
    """The record of the lock's holder; None without a lock, {} for one that cannot be read (still held)."""
    try:
        text = (cell_dir / LOCK_NAME).read_text()
    except FileNotFoundError:
        return None
    try:
        holder = json.loads(text)
    except json.JSONDecodeError:
        return {}
    return holder if isinstance(holder, dict) else {}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def _stale(holder: dict[str, Any], host: str) -> bool:
    pid = holder.get("pid")
    return holder.get("host") == host and isinstance(pid, int) and not _alive(pid)


def is_held(cell_dir: Path) -> bool:
    """Whether a runner holds the cell now: a lock that is not stale (a lock from another host counts as held)."""
    holder = read_holder(cell_dir)
    return holder is not None and not _stale(holder, socket.gethostname())


@contextlib.contextmanager
def cell_lock(cell_dir: Path) -> Iterator[dict[str, Any] | None]:
    """Hold the cell for the `with` block: yields None when this process holds it (released on exit), else the
    holder's record (the caller skips the cell)."""
    path = cell_dir / LOCK_NAME
    me = {"host": socket.gethostname(), "pid": os.getpid(), "started": time.time()}
    for _ in range(2):
        if _create(path, me):
            break
        holder = read_holder(cell_dir)
        if holder is not None and not _stale(holder, me["host"]):
            yield holder
            return
        path.unlink(missing_ok=True)  # stale (or released in between): try once more
    else:
        yield read_holder(cell_dir) or {}
        return
    try:
        yield None
    finally:
        holder = read_holder(cell_dir)
        if holder is not None and holder.get("pid") == me["pid"] and holder.get("host") == me["host"]:
            path.unlink(missing_ok=True)


@contextlib.contextmanager
def held_lock(folder: Path, log: Callable[[str], None] = print, poll_s: float = 10.0) -> Iterator[None]:
    """Hold `folder`'s lock for the `with` block, waiting while another runner holds it (a reward model that cells
    of one sweep share: the second runner waits, then reuses what the first finished)."""
    folder.mkdir(parents=True, exist_ok=True)
    told = False
    while True:
        with cell_lock(folder) as holder:
            if holder is None:
                yield
                return
        if not told:
            log(f"waiting for {folder} (held by {holder.get('host', '?')} pid {holder.get('pid', '?')})")
            told = True
        time.sleep(poll_s)
