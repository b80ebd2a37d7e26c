"""Folders on a full or a read-only file system, for the tests of what prefmoe does when a write is refused.

A small tmpfs (full disk) and a read-only bind mount need `mount`, i.e. root on Linux; where that fails the tests
that need them are skipped with the reason. As root, `chmod` does not stop writes, so the read-only folder is a
bind mount there; a non-root user gets a chmod 0555 folder instead.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest


def _mount(*args: str) -> bool:
    if shutil.which("mount") is None:
        return False
    return subprocess.run(["mount", *args], capture_output=True).returncode == 0


def _umount(path: Path) -> None:
    if subprocess.run(["umount", str(path)], capture_output=True).returncode != 0:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def _can_mount() -> bool:
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        return False
    with tempfile.TemporaryDirectory() as tmp:
        if not _mount("-t", "tmpfs", "-o", "size=64k", "tmpfs", tmp):
            return False
        _umount(Path(tmp))
    return True


CAN_MOUNT = _can_mount()
needs_mount = pytest.mark.skipif(not CAN_MOUNT, reason="mounting a size-limited tmpfs needs root and `mount` "
                                                       "(not available here)")
needs_read_only = pytest.mark.skipif(
    not CAN_MOUNT and (not hasattr(os, "geteuid") or os.geteuid() == 0),
    reason="a read-only folder needs a read-only bind mount as root (mount is not available here)")


@contextlib.contextmanager
def small_filesystem(path: Path, size: str) -> Iterator[Path]:
    """`path` as a tmpfs of `size` (e.g. "48k"): writes past it fail with ENOSPC."""
    path.mkdir(parents=True, exist_ok=True)
    assert _mount("-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)), "mount failed"
    try:
        yield path
    finally:
        _umount(path)


@contextlib.contextmanager
def read_only_folder(path: Path) -> Iterator[Path]:
    """`path` as a folder no file can be written in (EROFS under a bind mount, EACCES under chmod)."""
    source = path.with_name(path.name + "-source")
    source.mkdir(parents=True, exist_ok=True)
    path.mkdir(parents=True, exist_ok=True)
    if CAN_MOUNT:
        assert _mount("--bind", str(source), str(path)), "bind mount failed"
        try:
            assert _mount("-o", "remount,bind,ro", str(path)), "read-only remount failed"
            yield path
        finally:
            _umount(path)
    else:
        path.chmod(0o555)
        try:
            yield path
        finally:
            path.chmod(0o755)


def leftovers(folder: Path) -> list[str]:
    """Temporary files an atomic write left behind (`.NAME.RANDOM.SUFFIX`)."""
    return sorted(p.name for p in folder.rglob(".*") if p.is_file() and p.name != ".lock")
