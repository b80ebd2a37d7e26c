"""`--device auto|cpu|cuda`: one rule for every stage that runs torch."""

from __future__ import annotations

import os
import platform
from pathlib import Path

import torch

from prefmoe.errors import PrefMoEError

DEVICES = ("auto", "cpu", "cuda")
"""The names --device takes everywhere (resolve_device also accepts `cuda:N`)."""


def resolve_device(device: str) -> torch.device:
    """`auto` is cuda when available, else cpu; `cuda` without a GPU is a user error."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise PrefMoEError(f"unknown device {device!r} (choose auto, cpu or cuda)")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise PrefMoEError(f"device {device!r} requested but torch sees no CUDA GPU; use --device cpu or auto")
    return torch.device(device)


def machine_name() -> str:
    """`<CPU model>, <N> cores` (plus the GPU where torch sees one): recorded with every timing, since machines differ
    between sessions (AMD EPYC without AMX, Intel Xeon with AMX) and a time means little without its machine."""
    cpu = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text(errors="replace").splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    name = f"{cpu}, {cores} cores"
    if torch.cuda.is_available():
        name += f", {torch.cuda.get_device_name(0)}"
    return name
