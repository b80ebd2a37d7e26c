"""The dict round trip every config dataclass shares (run directories store configs as JSON), and config files."""

from __future__ import annotations

import dataclasses
import inspect
import json
import os
from pathlib import Path
from typing import Any, ClassVar, Self

from prefmoe.errors import PrefMoEError, did_you_mean

SCALAR_TYPES: dict[str, type] = {"int": int, "float": float, "str": str, "bool": bool}
"""The field types a config file or a generated flag may set, by their annotation's name."""


def field_type(field: dataclasses.Field[Any]) -> tuple[type, bool]:
    """(scalar type, may be None) of a config field annotated `int`, `float | None`, `str`, ... (str otherwise)."""
    parts = [p.strip() for p in str(field.type).split("|")]
    base = next((SCALAR_TYPES[p] for p in parts if p in SCALAR_TYPES), str)
    return base, "None" in parts


def read_config_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The mapping a JSON (.json) or YAML (.yaml, .yml; needs PyYAML) config file holds; errors name the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise PrefMoEError(f"{path}: cannot read the config file ({exc.strerror or exc})") from None
    if path.suffix.lower() in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:
            raise PrefMoEError(f"{path}: a YAML config needs the pyyaml package (pip install pyyaml), or write it "
                               "as JSON") from None
        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise PrefMoEError(f"{path}: not valid YAML ({' '.join(str(exc).split())[:120]})") from None
    elif path.suffix.lower() == ".json":
        try:
            doc = json.loads(text)
        except ValueError as exc:
            raise PrefMoEError(f"{path}: not valid JSON ({exc})") from None
    else:
        raise PrefMoEError(f"{path}: a config file is .json, .yaml or .yml")
    if not isinstance(doc, dict):
        raise PrefMoEError(f"{path}: expected a mapping of settings, got {type(doc).__name__}")
    return doc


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
    def values_from_file(cls, path: str | os.PathLike[str]) -> dict[str, Any]:
        """The settings of a config file, checked against this config's fields: an unknown key (with the closest
        field) or a value of the wrong type is a PrefMoEError naming the file."""
        values = read_config_file(path)
        fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        for key, value in values.items():
            if key not in fields:
                raise PrefMoEError(f"{path}: unknown key {key!r}{did_you_mean(str(key), fields)} (the keys are "
                                   f"{cls.__name__}'s fields: {', '.join(fields)})")
            base, optional = field_type(fields[key])
            if not _fits(value, base, optional):
                raise PrefMoEError(f"{path}: {key} must be {base.__name__}{' or null' if optional else ''}, "
                                   f"got {value!r}")
        return {k: float(v) if field_type(fields[k])[0] is float and v is not None else v for k, v in values.items()}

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


def _fits(value: Any, base: type, optional: bool) -> bool:
    if value is None:
        return optional
    if isinstance(value, bool):
        return base is bool
    return isinstance(value, base) or (base is float and isinstance(value, int))
