"""The dict round trip every config dataclass shares (run directories store configs as JSON)."""

from __future__ import annotations

import dataclasses
from typing import Any, Self

from prefmoe.errors import PrefMoEError


class ConfigDict:
    """Mixin for frozen config dataclasses: `to_dict`, `from_dict` (unknown fields raise), `replace`."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> Self:
        known = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(values) - known)
        if unknown:
            raise PrefMoEError(f"{cls.__name__}: unknown field(s) {', '.join(unknown)}")
        return cls(**values)

    def check_fields(self, checks: dict[str, bool]) -> None:
        """Raise PrefMoEError naming the first field whose check is False (call from `__post_init__`)."""
        for name, ok in checks.items():
            if not ok:
                raise PrefMoEError(f"{type(self).__name__}: invalid {name} = {getattr(self, name)!r}")

    def replace(self, **overrides: Any) -> Self:
        """A copy with the non-None overrides applied; unknown names raise PrefMoEError."""
        return self.from_dict({**self.to_dict(), **{k: v for k, v in overrides.items() if v is not None}})
