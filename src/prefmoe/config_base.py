"""The dict round trip every config dataclass shares (run directories store configs as JSON)."""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any, ClassVar, Self

from prefmoe.errors import PrefMoEError


class ConfigDict:
    """Mixin for frozen config dataclasses: `to_dict`, `from_dict` (unknown fields raise), `replace`."""

    later_fields: ClassVar[dict[str, Any]] = {}
    """Fields added after a config's first release, with their defaults: `to_dict` leaves them out while they hold
    the default, so dicts (and the ids and run folders made from them) written before they existed stay valid."""

    def to_dict(self) -> dict[str, Any]:
        values = dataclasses.asdict(self)  # type: ignore[call-overload]
        for name, default in self.later_fields.items():
            if values[name] == default:
                del values[name]
        return values

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> Self:
        known = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(values) - known)
        if unknown:
            raise PrefMoEError(f"{cls.__name__}: unknown field(s) {', '.join(unknown)}")
        return cls(**values)

    @classmethod
    def field_doc(cls, name: str) -> str:
        """The docstring right below field `name` in the class source ("" where the field has none): --help text."""
        source = inspect.getsource(cls)
        marker = f"\n    {name}:"
        if marker not in source:
            return ""
        below = source.split(marker, 1)[1].split("\n", 1)[1].lstrip()
        return " ".join(below[3:].split('"""', 1)[0].split()) if below.startswith('"""') else ""

    def check_fields(self, checks: dict[str, bool]) -> None:
        """Raise PrefMoEError naming the first field whose check is False (call from `__post_init__`)."""
        for name, ok in checks.items():
            if not ok:
                raise PrefMoEError(f"{type(self).__name__}: invalid {name} = {getattr(self, name)!r}")

    def replace(self, **overrides: Any) -> Self:
        """A copy with the non-None overrides applied; unknown names raise PrefMoEError."""
        return self.from_dict({**self.to_dict(), **{k: v for k, v in overrides.items() if v is not None}})
