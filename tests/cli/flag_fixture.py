"""A small config for the generated-flag tests (its field docstrings are read from this file)."""

from __future__ import annotations

from dataclasses import dataclass

from prefmoe.config_base import ConfigDict


@dataclass(frozen=True)
class Toy(ConfigDict):
    steps: int = 1
    """Gradient updates,
    one per batch."""
    rate: float | None = None
    """Learning rate."""
    name: str = "a"
    sizes: tuple[int, ...] = ()
    on: bool = True
