"""`--device auto|cpu|cuda`: one rule for every stage that runs torch."""

from __future__ import annotations

import torch

from prefmoe.errors import PrefMoEError


def resolve_device(device: str) -> torch.device:
    """`auto` is cuda when available, else cpu; `cuda` without a GPU is a user error."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise PrefMoEError(f"unknown device {device!r} (choose auto, cpu or cuda)")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise PrefMoEError(f"device {device!r} requested but torch sees no CUDA GPU; use --device cpu or auto")
    return torch.device(device)
