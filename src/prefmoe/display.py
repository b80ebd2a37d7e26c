"""How the command line prints a number: one marker for a missing or non-finite value, one default precision.

Every human-readable summary (`prefmoe data info`, `labels info`, `reward train|eval`, `relabel`, `run`) prints its
numbers through these, so a value that is absent reads `-` everywhere and a correlation or accuracy has the same
digits in every command. JSON output (`--json`) is untouched: it carries the full values.
"""

from __future__ import annotations

import math
from typing import Any

MISSING = "-"
"""What a value that is absent (None) or not finite (NaN, inf) prints as."""

DIGITS = 3
"""Decimals of a fraction, a correlation, a loss or an AMI."""


def _finite(value: Any) -> bool:
    return value is not None and not (isinstance(value, float) and not math.isfinite(value))


def number(value: Any, digits: int = DIGITS) -> str:
    """`value` for a reader: floats with `digits` decimals and thousands separators, ints with separators, other
    values (a task name, a list) as `str`, and `MISSING` for None or a non-finite float."""
    if not _finite(value):
        return MISSING
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        return f"{value:,.{digits}f}"
    if isinstance(value, int):
        return f"{value:,}"
    return str(value)


def percent(fraction: Any, digits: int = 1) -> str:
    """A fraction (0.853) as a percentage (`85.3%`); `MISSING` for None or a non-finite value."""
    return f"{100 * float(fraction):.{digits}f}%" if _finite(fraction) else MISSING
